"""Scenario schema and loading, launcher, CLI, Zenoh config files."""
