"""The DuckDB warehouse over the data root: schema (`schema/*.sql`), loading (`load`), the sources it
reads (`sources`) and queries, canned (`queries/*.sql`) or free, over a read-only connection (`query`)."""
