"""Built-in test plans (TOML files); this file makes them package data."""
