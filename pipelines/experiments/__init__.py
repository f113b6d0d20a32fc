"""The paper's section 5 as experiments, one module each: its SUMO runs (sized by the profile, on
the inputs the graph hands it) and its report section.

- `e1_methods`: every method at MPR 1, medium volume (Table 4, Figs. 6–7).
- `e2_mixed_traffic`: the champion over MPR × volume; CAVs and HDVs apart (Figs. 8–9).
- `e3_ablations`: CRR retrained on each ablated MDP (Fig. 10).
- `e4_reward_weights`: CRR retrained over the weight1 × weight2 grid (Fig. 11).
- `e5_robustness`: the champion under each communication and sensor fault (Table 5).
- `e6_decision_time`: CRR against MPC over sampled decisions (§5.2.1).

To add an experiment: a module with its `EXPERIMENT` (`common.Experiment`: name, title, `run`,
`report`), listed in `EXPERIMENTS` below, and an asset in `ilsg_assets/defs/experiments/assets.py`
that hands it its inputs.
"""

from pipelines.experiments import (e1_methods, e2_mixed_traffic, e3_ablations, e4_reward_weights, e5_robustness,
                                   e6_decision_time)
from pipelines.experiments.common import Experiment, Inputs, Outcome, experiment_dir, read_run
from pipelines.code_versions import code_fingerprint
from pipelines.paths import DataRoot, code_version

#: In the paper's order; the report shows them so.
EXPERIMENTS: tuple[Experiment, ...] = (e1_methods.EXPERIMENT, e2_mixed_traffic.EXPERIMENT, e3_ablations.EXPERIMENT,
                                       e4_reward_weights.EXPERIMENT, e5_robustness.EXPERIMENT,
                                       e6_decision_time.EXPERIMENT)
BY_NAME = {e.name: e for e in EXPERIMENTS}


def computed_by_other_code(root: DataRoot, fingerprint: str | None = None) -> dict[str, str]:
    """Experiment -> the code version its results were computed by, for those whose code
    (`code_versions.code_fingerprint`, recorded in run.json) is not `fingerprint` (this checkout's): after a
    pull, results of the previous metric and evaluation code would otherwise read as this code's.
    A commit that changed only the docs keeps the fingerprint. Experiments that never ran are left
    out; one recorded before fingerprints were is compared by its commit."""
    current = code_fingerprint() if fingerprint is None else fingerprint
    found = {}
    for e in EXPERIMENTS:
        try:
            run = read_run(root, e.name)
        except FileNotFoundError:
            continue
        recorded = run.get("code_version", "unknown")
        if "code_fingerprint" in run:
            changed = run["code_fingerprint"] != current
        else:  # recorded before fingerprints were: by its commit (git only then)
            changed = recorded != code_version()
        if changed:
            found[e.name] = recorded
    return found


__all__ = ["EXPERIMENTS", "BY_NAME", "Experiment", "Inputs", "Outcome", "computed_by_other_code",
           "experiment_dir", "read_run"]
