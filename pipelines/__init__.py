"""The stages' logic as plain Python: importable and testable without Dagster."""
