"""The `ilsg` command line."""
