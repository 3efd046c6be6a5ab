"""The perception stage service (stateless; parse, call the core, map errors)."""
