"""The executor of every job: Dagster's default one, inside the data root's one-writer lock.

Runs that the daemon launches (the landing sensor's, automation's, the schedule's, the UI's) hold
`pipelines.writer_lock` for their whole execution, as `ilsg run` does: a run launched while
another writer holds the data root waits for it (and says so in its log), then runs. Together
with `max_concurrent_runs: 1` in dagster.yaml, one run at a time writes to a data root.
`execute_in_process` (what `ilsg run` and the tests use) runs under its caller's lock instead.
"""

import time
from contextlib import ExitStack

import dagster as dg
# Not exported by `dagster`: an engine event's payload, and whether the run was asked to stop (a run
# worker captures SIGINT/SIGTERM instead of raising it; the multiprocess executor polls the same flag).
from dagster._core.events import EngineEventData
from dagster._utils.interrupts import check_captured_interrupt

from pipelines.paths import DataRoot
from pipelines.writer_lock import DataRootBusy, describe, one_writer

#: Seconds between two tries of a waiting run.
POLL_S = 1.0


def data_root_of(run_config: dict) -> DataRoot:
    """The data root a run writes to: the `ilsg` resource's `home` in its run config, else `$ILSG_HOME`."""
    config = (((run_config or {}).get("resources") or {}).get("ilsg") or {}).get("config") or {}
    return DataRoot.resolve(config.get("home") if isinstance(config, dict) else None)


class OneWriterExecutor(dg.Executor):
    """Takes the data root's writer lock, waiting for it as long as another writer needs (cancel the run
    in the UI to stop waiting), then lets the default executor run the plan."""

    def __init__(self, inner: dg.Executor):
        self._inner = inner

    @property
    def retries(self):
        return self._inner.retries

    @property
    def step_dependency_config(self):
        return self._inner.step_dependency_config

    def execute(self, plan_context, execution_plan):
        root = data_root_of(plan_context.run_config)
        what = f"Dagster run {plan_context.run_id} ({plan_context.job_name})"
        stack, told = ExitStack(), False
        while True:
            try:
                stack.enter_context(one_writer(root, what))
                break
            except DataRootBusy as busy:
                if not told:
                    told = True
                    yield dg.DagsterEvent.engine_event(
                        plan_context, f"waiting for the data root {root.home}: {describe(busy.holder)} is writing "
                                      "to it (one writer at a time)", EngineEventData())
                if check_captured_interrupt():
                    raise dg.DagsterExecutionInterruptedError("interrupted while waiting for the data root") from None
                time.sleep(POLL_S)
        with stack:
            yield dg.DagsterEvent.engine_event(plan_context, f"holds the writer lock of {root.home}", EngineEventData())
            yield from self._inner.execute(plan_context, execution_plan)


def _create(init_context) -> dg.Executor:
    return OneWriterExecutor(dg.multi_or_in_process_executor.executor_creation_fn(init_context))


one_writer_executor = dg.ExecutorDefinition(
    name="one_writer",
    config_schema=dg.multi_or_in_process_executor.config_schema,
    requirements=dg.multi_or_in_process_executor.get_requirements,
    executor_creation_fn=_create,
    description="Dagster's default executor (multiprocess, or in_process by config) inside the data root's "
                "one-writer lock.",
)

@dg.definitions
def executor_defs() -> dg.Definitions:
    return dg.Definitions(executor=one_writer_executor)
