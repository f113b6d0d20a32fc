"""The thin Dagster layer: assets, checks, partitions, resources, sensors over `pipelines/`, `models/`, `warehouse/`."""
