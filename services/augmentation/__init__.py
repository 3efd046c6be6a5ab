"""The augmentation stage service (stateless; parse, call the core, map errors)."""
