# Dagster instance settings with PostgreSQL storage: what `ilsg` copies to $ILSG_HOME/dagster/dagster.yaml
# (instead of dagster.yaml) when ILSG_POSTGRES_URL is set. Runs, events, schedules and sensor cursors
# then live in that database (dagster-postgres), the URL read by Dagster itself from the environment;
# the Optuna studies share the database, in their own schema (pipelines/learning/studies.py). The rest
# is dagster.yaml's, unchanged (tests/test_deploy.py holds the two together).
storage:
  postgres:
    postgres_url:
      env: ILSG_POSTGRES_URL
telemetry:
  enabled: false
concurrency:
  runs:
    # One writer per data root (README "Guarantees"): see dagster.yaml.
    max_concurrent_runs: 1
  pools:
    # SUMO-heavy assets join pool "sumo"; two cores, so two at a time.
    default_limit: 2
run_monitoring:
  enabled: true
