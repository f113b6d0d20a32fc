"""Ingest: a CitySim drop in `landing/` becomes validated parquet in the lake."""
