"""What every pgg service shares: settings base, problem+json, body limits, metrics."""
