"""Built-in protocol definitions (TOML files); this file makes them package data."""
