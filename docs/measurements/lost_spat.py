"""Why the champion stalls under V2I loss (E5; README "Known gaps"). After `make run`:

    .venv/bin/python docs/measurements/lost_spat.py .ilsg

The paper's defaults for lost SPaT (t_cur = t_next = p_cur = 0, `features.NO_SPAT`) are, to within
the data's 0.1 s, the state of the last instant of a red: a non-green whose phase and wait both end
now. The guard clips t_cur = 0 up to the data's minimum, so every decision counts as out of support,
but the state it acts on is one the data holds. This prints what the data's drivers do there
(stopped ones wait for the green, which in the data comes a moment later; moving ones brake) and
what the champion does on the same training states with their SPaT replaced by the defaults, and
on their true SPaT: where the state never moves on from "the red ends now", it keeps doing that.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import polars as pl

from models import load_checkpoint
from models.registry import Registry
from pipelines import features as F
from pipelines.drops.dataset import read_dataset
from pipelines.paths import DataRoot

#: A red's last second, as the data encodes it: not green, the wait for the green under a second.
RED_ENDS = (pl.col("p_cur") == 0) & (pl.col("t_next") < 1.0)
#: Below this speed (m/s) a vehicle counts as stopped (the reward's low-speed threshold).
STOPPED_MPS = 0.5


def main(home: str) -> None:
    root = DataRoot(Path(home).resolve())
    ds = read_dataset(root)
    model = load_checkpoint(Registry(root).checkpoint("champion"))
    names = list(model.inputs.features)
    tr = ds.transitions
    print("training support of the SPaT features: " + ", ".join(
        f"{n} [{tr[n].min():g}, {tr[n].max():g}]" for n in F.NO_SPAT))
    ends = tr.filter(RED_ENDS).with_columns((pl.col("v") < STOPPED_MPS).alias("stopped"))
    states = ends.select(names).to_numpy()
    lost = states.copy()
    for n, value in F.NO_SPAT.items():
        if n in names:
            lost[:, names.index(n)] = value
    ends = ends.with_columns(pl.Series("policy_a", model.act(states).mean(axis=0)),
                             pl.Series("policy_a_lost_spat", model.act(lost).mean(axis=0)))
    table = (ends.group_by("stopped").agg(pl.len().alias("samples"), pl.col("d").median().alias("d_median_m"),
                                          pl.col("v").mean().alias("v_mean"), pl.col("a").mean().alias("data_a_mean"),
                                          pl.col("policy_a").mean().alias("policy_a_mean"),
                                          pl.col("policy_a_lost_spat").mean().alias("policy_a_lost_spat_mean"))
             .sort("stopped"))
    print(f"training samples in a red's last second (p_cur = 0, t_next < 1 s): {ends.height} of {tr.height}; "
          f"the champion's mean action (m/s², mean over its members) on them with their own SPaT and with the "
          f"V2I-loss defaults {F.NO_SPAT}:")
    with pl.Config(tbl_hide_dataframe_shape=True, tbl_hide_column_data_types=True, float_precision=3):
        print(table)
    print(f"out of support with the defaults: {float(np.mean(model.out_of_support(lost))):.0%} of these states "
          f"(t_cur = 0 is below the data's minimum, {tr['t_cur'].min():g} s)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".ilsg")
