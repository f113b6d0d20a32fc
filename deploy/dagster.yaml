# The Dagster instance of a deployment (docker-compose.yaml mounts it as $DAGSTER_HOME/dagster.yaml):
# runs, events and schedules in PostgreSQL, the URL read from the environment by Dagster itself. The
# daemon queues runs and launches them one at a time (the data root has one writer, README
# "Guarantees"); the launcher starts each run in the code server's container, where the data root is.
storage:
  postgres:
    postgres_url:
      env: ILSG_POSTGRES_URL
run_coordinator:
  module: dagster.core.run_coordinator
  class: QueuedRunCoordinator
run_launcher:
  module: dagster.core.launcher
  class: DefaultRunLauncher
compute_logs:
  module: dagster.core.storage.local_compute_log_manager
  class: LocalComputeLogManager
  config:
    base_dir: /opt/dagster/home/logs
telemetry:
  enabled: false
concurrency:
  runs:
    max_concurrent_runs: 1
  pools:
    # SUMO-heavy assets join pool "sumo": one episode per core of the code server's machine.
    default_limit: 4
run_monitoring:
  enabled: true
