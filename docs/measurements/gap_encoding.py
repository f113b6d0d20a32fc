"""Measure the leader-gap encoding (README "Learning", models/inputs.py). After `make run`:

    ILSG_HOME=.ilsg .venv/bin/python docs/measurements/gap_encoding.py .ilsg

The same CRR (quick sizes, the quick study's best trial, the champion's hyperparameters) trained
with dd read raw (standardised with the 1000 m no-leader default) and with dd clipped at 100 m plus
a has-leader flag; both evaluated beside IDM in E1's setting (MPR 1, medium volume, the profile's
seeds, the dataset's control zone). Prints the CAV summary and the encoded dd's std.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import polars as pl

from models.crr import CRR, CRRConfig
from models.data import from_transitions
from models.inputs import NetworkInput
from models.registry import Registry
from models.training import train_offline
from pipelines.drops.dataset import read_dataset
from pipelines.evaluation.runs import evaluate, scenario_grid
from pipelines.experiments import base_scenario
from pipelines.paths import DataRoot
from pipelines.profiles import get_profile

COLUMNS = ["method", "reached_line_share", "travel_time_mean", "stopped_share", "ood_share", "ttc_mean",
           "jerk_mean", "near_miss_2s", "near_miss_05s", "time_headway_mean", "collisions"]


def main(home: str) -> None:
    root, prof = DataRoot(Path(home)), get_profile("quick")
    ds = read_dataset(root)
    params = {k: v for k, v in Registry(root).card("champion")["hyperparameters"].items()
              if k not in ("seeds", "device")}
    params["hidden"] = tuple(params["hidden"])
    train = ds.transitions.filter(pl.col("split") == "train")
    features = tuple(ds.manifest["state_features"])
    out = {}
    for name, clip in (("raw_dd", None), ("gap_clip_100", 100.0)):
        inputs = NetworkInput.fit(features, train.select(features).to_numpy(), ds.manifest["support"],
                                  gap_clip_m=clip)
        model = CRR(CRRConfig(seeds=tuple(range(prof.train_seeds)), **params), inputs)
        t0 = time.time()
        train_offline(model, from_transitions(train, inputs), prof.train_steps, 1)
        out[name] = {"dd_std_encoded": inputs.std[features.index("dd")], "train_s": round(time.time() - t0, 1),
                     "path": str(model.save(root.home / f"gap_{name}.pt"))}
    methods = {n: f"policy:{v['path']}" for n, v in out.items()} | {"idm": "idm"}
    specs = scenario_grid(methods, [1.0], ["medium"], prof.eval_seeds,
                          base_scenario(prof, ds.manifest["control_zone"]["start_m"]))
    summary = evaluate(specs, root, workers=prof.eval_workers).summary(["method", "is_cav"])
    with pl.Config(tbl_cols=-1, tbl_width_chars=250, float_precision=3):
        print(summary.filter(pl.col("is_cav")).select(COLUMNS))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":  # the evaluation's worker processes are spawned: import without running
    main(sys.argv[1])
