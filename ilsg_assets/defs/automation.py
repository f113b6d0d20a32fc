"""What keeps the graph up to date without anyone pressing a button.

- A new drop in `landing/`: the landing sensor adds its partition and runs `drop_job` for it;
  every asset downstream carries `CHAIN` (eager declarative automation), so the automation
  sensor then brings the dataset, the policies, the experiments, the report and the warehouse
  up to date — without touching the other drops' partitions.
- Weekly: `champion_job` re-evaluates the champion (E1, E5) and refreshes the report and the
  warehouse, so a change of SUMO, code or faults shows without a new drop.
Both need the daemon: `make ui` (`dagster dev`) runs it, or `dagster-daemon run` beside the webserver.
"""

import dagster as dg

from ilsg_assets.defs.ingest.sensors import DROP_ASSETS

#: Materialize when an upstream asset was updated (or is about to be), once nothing upstream is missing.
CHAIN = dg.AutomationCondition.eager()


#: Everything over all drops, in dependency order (the main job's second half).
chain_job = dg.define_asset_job(
    "chain_job",
    selection=dg.AssetSelection.all() - dg.AssetSelection.assets(*DROP_ASSETS),
    description="The dataset over all drops, tuning, training, experiments, report and warehouse.",
)

champion_job = dg.define_asset_job(
    "champion_job",
    selection=dg.AssetSelection.assets("e1_methods", "e5_robustness", "report", "warehouse"),
    description="Re-evaluate the registered policies and the champion (E1, E5); refresh report and warehouse.",
)

weekly_champion_schedule = dg.ScheduleDefinition(
    name="weekly_champion_evaluation", job=champion_job, cron_schedule="0 3 * * 1",
    default_status=dg.DefaultScheduleStatus.RUNNING,
    description="Mondays 03:00: the champion re-evaluated in SUMO (E1 and E5).",
)

automation_sensor = dg.AutomationConditionSensorDefinition(
    "ilsg_automation", target=dg.AssetSelection.all(), default_status=dg.DefaultSensorStatus.RUNNING,
    minimum_interval_seconds=30,
    description="Evaluates the assets' automation conditions: a new drop brings everything downstream up to date.",
)
