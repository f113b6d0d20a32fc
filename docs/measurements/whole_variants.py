"""Run one experiment's retraining whole — E3's ablations or E4's reward cells at the profile's
`ablation_train_steps`, through the experiment's own code (`pipelines.experiments.variants`:
variant datasets, `recipe.offline_variants`, registration, then its SUMO episodes) — to check the
row `paper_profile.py` extrapolates for it from a fraction of its steps.

    ILSG_HOME=/tmp/ph .venv/bin/python docs/measurements/whole_variants.py e3 --champion crr-v1 \
        --out docs/measurements/whole_e3_zen5.json

The data root must hold the profile's dataset and a registered CRR (`paper_profile.py --stages 1
--keep --home /tmp/ph`, then `ilsg --profile paper train --algo crr --register`). The variants with
the champion's own MDP (E3's full model, E4's cell (1, 1)) are left out, as the row leaves them
out: a paper run reuses the champion's training for them (`Registry.find_trained`), and here the
champion may have been trained by other code. Writes the wall time of each part, every ensemble's
fit as its worker timed it, and the row's figures when `--row` names a paper_profile JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path

from paper_profile import H, both_busy, captured_fits, untimed_members  # this folder's: the same seam and arithmetic as its rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("experiment", choices=["e3", "e4"])
    ap.add_argument("--champion", required=True, help="the registered CRR whose hyperparameters the variants take")
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--row", type=Path, default=None,
                    help="a paper_profile JSON of this machine whose row for the stage is compared")
    args = ap.parse_args()

    from models.hardware import machine
    from models.registry import Registry
    from pipelines.drops.dataset import read_dataset
    from pipelines.experiments import e3_ablations, e4_reward_weights, variants as V
    from pipelines.experiments.common import Inputs
    from pipelines.paths import DataRoot, code_version
    from pipelines.profiles import get_profile

    if not os.environ.get("ILSG_HOME"):
        ap.error("set ILSG_HOME to the data root that holds the dataset and --champion")
    root = DataRoot.resolve(os.environ["ILSG_HOME"])
    p = get_profile(args.profile)
    ds = read_dataset(root)
    Registry(root).card(args.champion)  # fails early, naming the version, when it is not there
    t0 = time.perf_counter()

    def log(msg: str) -> None:
        print(f"{time.perf_counter() - t0:8.1f} s  {msg}", flush=True)

    inputs = Inputs(root, p, ds, args.champion, log=log)
    variants = {"e3": e3_ablations, "e4": e4_reward_weights}[args.experiment].retrained_variants(inputs)
    left_out = [n for n, v in variants.items() if V.has_champions_mdp(inputs, v)]
    variants = {n: v for n, v in variants.items() if n not in left_out}
    if not variants:
        ap.error(f"{args.experiment} on the {p.name} profile has no variant but the champion's own MDP "
                 f"({', '.join(left_out)}): nothing to retrain")

    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    parts = {}
    a = time.perf_counter()
    with captured_fits() as ensembles:
        trained = V.retrain(inputs, variants)
    untimed_members(ensembles, len(variants) * p.train_seeds, root, "--champion")
    parts["retrain_s"] = time.perf_counter() - a
    a = time.perf_counter()
    result = V.run_episodes(inputs, V.specs(inputs, trained), args.experiment.upper())
    parts["episodes_s"] = time.perf_counter() - a

    per_worker = defaultdict(float)
    for g in ensembles:
        per_worker[g["pid"]] += g["fit_s"]
    both, fit_wall = both_busy(ensembles)
    members = sum(g["members"] for g in ensembles)
    out = {"experiment": args.experiment, "started_utc": started,
           "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
           "command": " ".join([Path(sys.executable).name, *sys.argv]), "code_version": code_version(),
           "machine": machine(), "load_at_end": os.getloadavg(), "champion": args.champion,
           "steps": p.ablation_train_steps, "variants": sorted(trained), "left_out": left_out,
           "members": members, "ensembles": ensembles, "episodes": result.decisions.height,
           "fit_wall_s": round(fit_wall, 1), "both_workers_busy": round(both, 3), "busiest_worker_fit_s": round(max(per_worker.values()), 1),
           "seed_steps_per_s": round(members * p.ablation_train_steps / fit_wall, 1),
           **{k: round(v, 1) for k, v in parts.items()}, "total_h": round(sum(parts.values()) / H, 3)}
    if args.row:
        key = {"e3": "6_e3", "e4": "6_e4"}[args.experiment]
        data = json.loads(args.row.read_text())
        row = data["rows"][key]
        out["row"] = {"file": str(args.row), "key": key, "extrapolated_h": row["extrapolated_h"],
                      "measured_utc": row.get("measured_utc", data.get("started_utc")),
                      "code_version": row.get("code_version", data.get("code_version")),
                      "retrain_s_over_row": round(parts["retrain_s"] / row["extrapolated_s"], 3)}
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    log(f"retraining {parts['retrain_s'] / H:.2f} h, episodes {parts['episodes_s'] / 60:.1f} min; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
