"""`ilsg ui` serves the graph, and a materialization launched through it (as the UI does) succeeds."""

from __future__ import annotations

import time

from dagster_graphql import DagsterGraphQLClient

from tests.ilsg_cli.conftest import UI_DROP


def test_a_run_launched_through_the_webserver_materializes_the_drop(ui_server):
    port, home = ui_server
    client = DagsterGraphQLClient("127.0.0.1", port_number=port)
    # The sensor (on by default) adds the partition and starts its own run; wait for that first.
    deadline = time.time() + 120
    while not (home / "lake" / "raw_trajectories" / f"drop={UI_DROP}" / "part-0.parquet").exists():
        assert time.time() < deadline, "the landing sensor did not ingest the drop"
        time.sleep(2)
    run_id = client.submit_job_execution("drop_job", repository_location_name="ilsg",
                                         tags={"dagster/partition": UI_DROP})
    deadline = time.time() + 400  # beside the chain's run that declarative automation starts
    while (status := client.get_run_status(run_id).value) not in ("SUCCESS", "FAILURE", "CANCELED"):
        assert time.time() < deadline, f"run {run_id} still {status}"
        time.sleep(2)
    assert status == "SUCCESS"
