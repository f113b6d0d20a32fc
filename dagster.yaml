# Dagster instance settings. `ilsg` (and so `make run` / `make ui`) copies this file to
# $ILSG_HOME/dagster/ and sets DAGSTER_HOME there, so run, event and schedule storage live
# under the data root, never in the repository.
telemetry:
  enabled: false
concurrency:
  runs:
    # One writer per data root (README "Guarantees"): the daemon launches one run at a time, and
    # every launched run also holds the data root's writer lock (ilsg_assets/defs/executor.py), so it
    # waits while another writer (`ilsg run`, `ilsg replace-drop`) holds it. Steps inside a run still go
    # side by side (multiprocess executor, pools below).
    max_concurrent_runs: 1
  pools:
    # SUMO-heavy assets join pool "sumo"; two cores, so two at a time.
    default_limit: 2
run_monitoring:
  enabled: true
