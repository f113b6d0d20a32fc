"""When does a training curve stop moving? The evidence for the paper profile's E3/E4 retraining
length (`Profile.ablation_train_steps`, README "The paper profile").

Train a paper-size CRR first (5 seeds, 250 epochs x 200 steps, 3 curve episodes per seed and epoch):

    .venv/bin/python docs/measurements/paper_profile.py --stages 1 --keep --home /tmp/ph --out /tmp/ph.json
    ILSG_HOME=/tmp/ph .venv/bin/ilsg --profile paper train --algo crr --register
    .venv/bin/python docs/measurements/convergence.py --home /tmp/ph --version crr-v1

Each seed's curve metrics are averaged over windows of `--window` epochs. A window is compared
with the last one seed by seed (paired: the same seed's network at two points of its training, on
the same curve traffic, `CURVE_SEED`): the mean difference and its 95 % t-interval over the seeds.
A window is *the same* as the last when that whole interval lies within ±`--tolerance` of the last
window's value (equivalence, not "no significant difference": with five seeds an interval that
merely holds 0 lets a 30 % change pass). The curve has *settled* at the first window from which
every later window is the same in every metric. Writes convergence.json, convergence.md and the
card's Fig. 5 figure beside them.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import polars as pl

#: The curve metrics compared, and the tolerance of each as a fraction of the last window's value.
METRICS = ("return", "ttc_mean", "jerk_mean", "travel_time_mean", "reached_share")


def window_table(curve: list[dict], window: int) -> pl.DataFrame:
    """Per seed and window of `window` epochs (numbered by its last epoch's step): the metrics' mean."""
    df = pl.DataFrame(curve, infer_schema_length=None)
    return (df.with_columns(((pl.col("epoch") - 1) // window).alias("window"))
            .group_by("seed", "window").agg(pl.col("step").max(), *[pl.col(m).cast(pl.Float64).mean() for m in METRICS])
            .sort("window", "seed"))


def settled_from(rows: list[dict], key: str = "same") -> int | None:
    """The step of the first window from which every later window has `key` true."""
    return next((r["step"] for k, r in enumerate(rows) if all(x[key] for x in rows[k:])), None)


def compare(windows: pl.DataFrame, tolerance: float) -> list[dict]:
    """Each window against the last, paired by seed."""
    from pipelines.stats import t_quantile_975

    last = windows["window"].max()
    ref = windows.filter(pl.col("window") == last).sort("seed")
    rows = []
    for w in range(last + 1):
        cur = windows.filter(pl.col("window") == w).sort("seed")
        row = {"window": w, "step": int(cur["step"].max())}
        same = True
        for m in METRICS:
            d = cur[m].to_numpy() - ref[m].to_numpy()
            n = len(d)
            half = t_quantile_975(n - 1) * float(np.std(d, ddof=1)) / math.sqrt(n) if n > 1 else math.inf
            base = float(ref[m].mean())
            within = abs(float(d.mean())) + half <= tolerance * abs(base)
            row |= {m: float(cur[m].mean()), f"{m}_diff": float(d.mean()), f"{m}_ci": half, f"{m}_same": within}
            same &= within
        row["same"] = same
        rows.append(row)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--home", type=Path, required=True, help="the data root holding the trained version")
    ap.add_argument("--version", default="crr-v1")
    ap.add_argument("--window", type=int, default=10, help="epochs per window")
    ap.add_argument("--tolerance", type=float, default=0.10,
                    help="the same as the last window: the difference's interval within this fraction of its value")
    ap.add_argument("--out", type=Path, default=Path("docs/measurements/convergence.json"))
    args = ap.parse_args()

    from models.registry import Registry
    from pipelines.paths import DataRoot
    from pipelines.reports.tables import fmt, markdown_table
    from pipelines.reports.training import report_training

    card = Registry(DataRoot.resolve(args.home)).card(args.version)
    curve = card.get("evaluation_curve") or []
    if not curve:
        raise SystemExit(f"{args.version}: its card has no evaluation curve (trained with --no-eval?)")
    windows = window_table(curve, args.window)
    rows = compare(windows, args.tolerance)
    settled, settled_by = settled_from(rows), {m: settled_from(rows, f"{m}_same") for m in METRICS}
    fig_dir = args.out.with_suffix("")
    report_training([card], fig_dir, args.out.parent)
    data = {"version": args.version, "profile": card["profile"], "seeds": card["seeds"], "steps": card["steps"],
            "hyperparameters": card["hyperparameters"], "precision": card.get("precision"),
            "training": card.get("training"), "window_epochs": args.window, "tolerance": args.tolerance,
            "settled_step": settled, "settled_step_by_metric": settled_by, "windows": rows, "command": " ".join([Path(sys.executable).name, *sys.argv])}
    args.out.write_text(json.dumps(data, indent=1, default=str) + "\n")
    heads = ["steps (window end)", *[f"{m} (Δ to last ± CI)" for m in METRICS], "same as last"]
    table = markdown_table(heads, [[f"{r['step']:,}", *[f"{fmt(r[m], 3)} ({r[f'{m}_diff']:+.3f} ± {r[f'{m}_ci']:.3f})"
                                                        for m in METRICS], "yes" if r["same"] else "no"] for r in rows])
    md = (f"# When the paper-size CRR curve settles\n\n`{args.version}` ({card['profile']} profile, seeds "
          f"{card['seeds']}, {card['steps']:,} steps, {card.get('precision')}), trained on dataset "
          f"`{card['dataset_id'][:12]}`. Each seed's curve (3 episodes per "
          f"epoch on the same traffic) averaged over windows of {args.window} epochs; each window minus the last, "
          f"paired by seed, with its 95 % t-interval over the {len(card['seeds'])} seeds. A window is the same as the "
          f"last when the whole interval lies within ±{args.tolerance:.0%} of the last value.\n\n")
    md += f"**Settled from step {settled:,}**" if settled is not None else "**Not settled**"
    md += (" (every later window the same as the last in every metric). Per metric: "
           + ", ".join(f"{m} {'from ' + format(v, ',') if v is not None else 'never'}" for m, v in settled_by.items())
           + f".\n\n{table}\n\n![Fig. 5]({fig_dir.name}/training_curves.png)\n")
    args.out.with_suffix(".md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
