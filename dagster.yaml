# Dagster instance settings. `ilsg` (and so `make run` / `make ui`) copies this file to
# $ILSG_HOME/dagster/ and sets DAGSTER_HOME there, so run, event and schedule storage live
# under the data root, never in the repository.
telemetry:
  enabled: false
concurrency:
  runs:
    max_concurrent_runs: 2
  pools:
    # SUMO-heavy assets join pool "sumo"; two cores, so two at a time.
    default_limit: 2
run_monitoring:
  enabled: true
