"""Figures people would rather look at than read, as PNG bytes (matplotlib, Agg): one function
per kind of figure of the paper's section 5 and the MDP stage's state distributions, saved beside
the reports and embedded in the assets' metadata (`markdown_image`). Inputs are plain arrays and
small tables; reading the experiments is their sections' job (`pipelines/experiments/`).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence

import base64
import io

import numpy as np
import polars as pl

from pipelines.reports.tables import METHOD_ORDER

def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # no display on servers; chosen when a figure is made, not at import
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _pyplot().close(fig)
    return buf.getvalue()


def markdown_image(png: bytes, alt: str) -> str:
    return f"![{alt}](data:image/png;base64,{base64.b64encode(png).decode()})"



#: Signal states as the time–distance diagrams colour them (steps' `phase` column).
SIGNAL_COLOURS = {"G": "#2ca02c", "Y": "#f2b701", "R": "#d62728"}
SIGNAL_NAMES = {"G": "green", "Y": "yellow", "R": "red"}
#: Marks a run whose vehicles do not drive (`pipelines.experiments.driving`).
STALLED_COLOUR = "#b2182b"
#: Axis labels with units for the metrics the figures show.
AXIS_LABELS = {
    "ttc": "TTC [s]", "jerk": "|jerk| [m/s³]", "time_headway": "time headway [s]",
    "ttc_mean": "mean TTC [s]", "jerk_mean": "mean |jerk| [m/s³]", "time_headway_mean": "mean time headway [s]",
    "near_miss_2s": "near-miss rate TTC < 2 s", "near_miss_05s": "near-miss rate TTC < 0.5 s",
    "return": "average return", "travel_time_mean": "mean zone travel time [s]",
    "reached_share": "episodes reaching the stop line", "reached_line_share": "share reaching the stop line",
}
# One colour per method, the same in every figure (tab10, IDM grey as the do-nothing baseline).
_METHOD_COLOURS = {"crr": "#1f77b4", "bc": "#ff7f0e", "bcq": "#9467bd", "td3": "#8c564b",
                   "mpc": "#e377c2", "glosa": "#17becf", "idm": "#7f7f7f"}
_EXTRA = ["#bcbd22", "#2ca02c", "#d62728", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173"]
#: ECDF curves are drawn through this many quantiles: enough to look exact, cheap at any size.
ECDF_POINTS = 1000


def colours(names: Sequence[str]) -> dict[str, str]:
    """A stable colour per name: the method palette first, then the extra colours in order."""
    out, extra = {}, iter(_EXTRA * 4)
    for n in names:
        out[n] = _METHOD_COLOURS.get(n) or next(extra)
    return out


def sequential(names: Sequence, cmap: str = "viridis") -> dict[str, str]:
    """Colours along a sequential colormap, for ordered levels (traffic volumes)."""
    from matplotlib import colors as mcolors

    cm = _pyplot().get_cmap(cmap)
    n = max(len(names), 1)
    return {str(k): mcolors.to_hex(cm(0.15 + 0.7 * i / max(n - 1, 1))) for i, k in enumerate(names)}


#: CAVs and HDVs in the mixed-traffic figures.
VEHICLE_COLOURS = {"True": "#1f77b4", "False": "#ff7f0e"}


def ordered(names) -> list[str]:
    return sorted(set(names), key=lambda m: (METHOD_ORDER.index(m) if m in METHOD_ORDER else len(METHOD_ORDER), str(m)))


def _axes_grid(n: int, ncols: int, width: float = 4.2, height: float = 3.2, **kw):
    plt = _pyplot()
    ncols = max(1, min(ncols, n))
    nrows = int(np.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False, **kw)
    flat = list(np.ravel(axes))
    for ax in flat[n:]:
        ax.axis("off")
    return fig, flat[:n]


def _no_data(ax, text: str = "no data") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="#777777")


def ecdf_figure(samples: dict[str, dict[str, np.ndarray]], metrics: Sequence[str], title: str,
                xlabels: dict[str, str] | None = None) -> bytes:
    """ECDFs (paper Fig. 6): one panel per metric, one curve per method; the x axis ends at the
    99th percentile of the pooled values so the bulk of each distribution stays readable."""
    xlabels = {**AXIS_LABELS, **(xlabels or {})}
    fig, axes = _axes_grid(len(metrics), 3)
    col = colours(list(samples))
    for ax, m in zip(axes, metrics):
        pooled = [v for s in samples.values() if (v := s.get(m)) is not None and v.size]
        for name, s in samples.items():
            v = s.get(m)
            if v is None or v.size == 0:
                ax.plot([], [], color=col[name], label=f"{name} (no values)")
                continue
            q = np.linspace(0.0, 1.0, min(ECDF_POINTS, v.size))
            ax.step(np.quantile(v, q), q, where="post", color=col[name], lw=1.6, label=f"{name} (n={v.size:,})")
        if pooled:
            ax.set_xlim(left=min(0.0, float(np.min(np.concatenate(pooled)))),
                        right=float(np.quantile(np.concatenate(pooled), 0.99)) or None)
        else:
            _no_data(ax)
        ax.set_xlabel(xlabels.get(m, m))
        ax.set_ylabel("cumulative share")
        ax.set_ylim(0, 1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    return png_bytes(fig)


def _signal_runs(signal: pl.DataFrame, step_s: float) -> list[tuple[str, float, float]]:
    """(state, start, width) runs of the signal state over time from (t_s, phase) rows."""
    s = signal.unique("t_s").sort("t_s")
    if s.height == 0:
        return []
    t, p = s["t_s"].to_numpy(), s["phase"].to_list()
    runs, start = [], 0
    for i in range(1, len(p) + 1):
        if i == len(p) or p[i] != p[start] or t[i] - t[i - 1] > 1.5 * step_s:
            runs.append((p[start], float(t[start]), float(t[i - 1] - t[start] + step_s)))
            start = i
    return runs


def time_distance_figure(trajectories: dict[str, pl.DataFrame], signals: dict[str, pl.DataFrame], title: str,
                         step_s: float = 0.5, zone_start_m: float | None = None) -> bytes:
    """Time–distance diagrams (paper Fig. 7): one panel per method, each sampled vehicle's
    positions every step as points coloured by the signal state at that moment, the signal
    itself as a band at the stop line, the control zone's start as a dashed line. Point spacing
    shows speed. Where the trajectories carry `shield_cut` and `controlled`, a black cross marks
    each step the safety law cut the controller's command by more than `metrics.SHIELD_CUT_MPS2`
    (the law, not the controller, drove there) and the title gives their share."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from pipelines.metrics import SHIELD_CUT_MPS2

    names = list(trajectories)
    fig, axes = _axes_grid(len(names), 2, width=6.0, height=4.0, sharey=True)
    for ax, name in zip(axes, names):
        tr = trajectories[name]
        if tr.height == 0:
            _no_data(ax, "no controlled vehicle on the approach")
        for _, veh in tr.sort("t_s").group_by("veh_id", maintain_order=True):
            ax.plot(veh["t_s"], -veh["d"], color="#b0b0b0", lw=0.6, zorder=1)
        for state, colour in SIGNAL_COLOURS.items():
            pts = tr.filter(pl.col("phase") == state)
            ax.scatter(pts["t_s"], -pts["d"], s=5, color=colour, zorder=2, linewidths=0)
        panel = f"{name}: {tr['veh_id'].n_unique()} vehicles"
        if {"shield_cut", "controlled"} <= set(tr.columns) and tr["controlled"].any():
            cut = tr.filter(pl.col("controlled") & (pl.col("shield_cut") > SHIELD_CUT_MPS2))
            ax.scatter(cut["t_s"], -cut["d"], s=9, marker="x", color="black", zorder=3, linewidths=0.6)
            panel += f", law cut {cut.height / tr['controlled'].sum():.0%} of decisions"
        band = _signal_runs(signals.get(name, pl.DataFrame({"t_s": [], "phase": []})), step_s)
        for state, start, width in band:
            ax.broken_barh([(start, width)], (4.0, 12.0), facecolors=SIGNAL_COLOURS.get(state, "#333333"))
        ax.axhline(0.0, color="black", lw=0.8)
        if zone_start_m is not None:
            ax.axhline(-zone_start_m, color="black", lw=0.8, ls="--")
            ax.annotate("control zone starts", (ax.get_xlim()[0], -zone_start_m), xytext=(4, 3),
                        textcoords="offset points", fontsize=7)
        ax.set_title(panel)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("position [m] (stop line at 0)")
        ax.grid(alpha=0.3)
    handles = [Patch(color=c, label=f"{SIGNAL_NAMES[s]} ({s})") for s, c in SIGNAL_COLOURS.items()]
    if any("shield_cut" in tr.columns for tr in trajectories.values()):
        handles.append(Line2D([], [], marker="x", color="black", lw=0, label=f"law cut > {SHIELD_CUT_MPS2:g} m/s²"))
    fig.legend(handles=handles, loc="upper right", title="signal state", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 0.9, 1))
    return png_bytes(fig)


def line_panels(data: pl.DataFrame, x: str, series: str, metrics: Sequence[str], title: str, xlabel: str,
                series_label: Callable[[object], str] = str, band_label: str = "95 % CI over seeds",
                series_order: Sequence | None = None, palette: dict[str, str] | None = None) -> bytes:
    """One panel per metric, one line per `series` value over `x`, with a shaded band from the
    `<metric>_lo`/`_hi` columns where they are not null (Figs. 5, 8, 9)."""
    fig, axes = _axes_grid(len(metrics), 3)
    keys = list(series_order) if series_order is not None else sorted(data[series].unique().to_list(), key=str)
    col = {**colours([str(k) for k in keys]), **(palette or {})}
    for ax, m in zip(axes, metrics):
        drawn = False
        for k in keys:
            d = data.filter(pl.col(series) == k).sort(x)
            if d.height == 0 or d[m].drop_nulls().len() == 0:
                continue
            xs, ys = d[x].to_numpy(), d[m].to_numpy().astype(float)
            ax.plot(xs, ys, marker="o", ms=4, color=col[str(k)], label=series_label(k))
            if f"{m}_lo" in d.columns:
                lo = d[f"{m}_lo"].to_numpy().astype(float)
                hi = d[f"{m}_hi"].to_numpy().astype(float)
                if np.isfinite(lo).any():
                    ax.fill_between(xs, lo, hi, color=col[str(k)], alpha=0.2, lw=0)
            drawn = True
        if not drawn:
            _no_data(ax)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(AXIS_LABELS.get(m, m))
        ax.grid(alpha=0.3)
        if drawn:
            ax.legend(fontsize=7)
    fig.suptitle(f"{title}\n(shaded: {band_label})", fontsize=11)
    fig.tight_layout()
    return png_bytes(fig)


def box_panels(samples: dict[str, dict[str, np.ndarray]], metrics: Sequence[str], title: str,
               labels: dict[str, str] | None = None, not_driving: Collection[str] = ()) -> bytes:
    """Box plots (paper Fig. 10): one panel per metric, one box per group (median, quartiles,
    whiskers at 1.5 IQR; outliers not drawn, they would hide the boxes at this many points).
    `not_driving`: the groups whose vehicles do not drive, drawn pale and hatched under a red
    '(does not drive)' label, as `change_bars` draws them."""
    labels = labels or {}
    fig, axes = _axes_grid(len(metrics), 3, width=4.6)
    names = list(samples)
    for ax, m in zip(axes, metrics):
        data, pos, ticks = [], [], []
        for i, n in enumerate(names):
            v = samples[n].get(m)
            ticks.append(labels.get(n, n) + ("\n(does not drive)" if n in not_driving else "")
                         + ("" if v is not None and v.size else "\n(no values)"))
            if v is not None and v.size:
                data.append(v)
                pos.append(i)
        if data:
            boxes = ax.boxplot(data, positions=pos, widths=0.6, showfliers=False, patch_artist=True,
                               boxprops={"facecolor": "#c6dbef"}, medianprops={"color": "#08306b"})
            for box, i in zip(boxes["boxes"], pos):
                if names[i] in not_driving:
                    box.set(alpha=0.35, hatch="//", edgecolor=STALLED_COLOUR)
        else:
            _no_data(ax)
        ax.set_xticks(range(len(names)), ticks, rotation=30, ha="right", fontsize=8)
        for tick, n in zip(ax.get_xticklabels(), names):
            if n in not_driving:
                tick.set_color(STALLED_COLOUR)
        ax.set_xlim(-0.6, len(names) - 0.4)
        ax.set_ylabel(AXIS_LABELS.get(m, m))
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title)
    fig.tight_layout()
    return png_bytes(fig)


def heatmaps(grids: Sequence[tuple[str, list, list, np.ndarray, str]], xlabel: str, ylabel: str, title: str,
             not_driving: Collection[tuple[int, int]] = ()) -> bytes:
    """Heat maps (paper Fig. 11): one per (title, row values, column values, matrix, colormap);
    every cell annotated, cells without a result drawn grey and marked 'n/a'; the cells (row,
    column) in `not_driving` hatched in red and marked 'does not drive'."""
    plt = _pyplot()
    fig, axes = _axes_grid(len(grids), 2, width=5.0, height=4.2)
    for ax, (name, rows, cols, mat, cmap) in zip(axes, grids):
        m = np.ma.masked_invalid(np.asarray(mat, dtype=float))
        cm = plt.get_cmap(cmap).with_extremes(bad="#dddddd")
        im = ax.imshow(m, cmap=cm, origin="lower", aspect="auto")
        ax.set_xticks(range(len(cols)), [f"{c:g}" for c in cols])
        ax.set_yticks(range(len(rows)), [f"{r:g}" for r in rows])
        finite = m.compressed()
        mid = float(np.mean([finite.min(), finite.max()])) if finite.size else 0.0
        for i in range(len(rows)):
            for j in range(len(cols)):
                v = mat[i][j]
                text = "n/a" if not np.isfinite(v) else f"{v:.2f}"
                dark = np.isfinite(v) and (v < mid) == (not cmap.endswith("_r"))
                box = None
                if (i, j) in not_driving:  # a red hatched frame, the value in black on a white box
                    ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="//", lw=1.5,
                                               edgecolor=STALLED_COLOUR))
                    text, dark = text + "\ndoes not drive", False
                    box = {"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.8}
                ax.text(j, i, text, ha="center", va="center", fontsize=8, color="white" if dark else "black", bbox=box)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(name)
        fig.colorbar(im, ax=ax, label=name)
    fig.suptitle(title)
    fig.tight_layout()
    return png_bytes(fig)


def change_bars(faults: Sequence[str], metrics: Sequence[str], ours: dict[tuple[str, str], tuple],
                paper: dict[tuple[str, str], float], title: str,
                not_driving: dict[str, str] | None = None) -> bytes:
    """Relative change of each metric under each fault against no fault, in %, ours as bars
    with 95 % intervals, the paper's (Table 5) as black diamonds where it has the fault.
    `not_driving`: fault → a note, for the faults under which the policy does not drive; their
    bars are drawn pale and hatched, the tick and the note in red, so that a stalled vehicle's
    better TTC and jerk do not read as a gain."""
    plt = _pyplot()
    stalled = not_driving or {}
    fig, ax = plt.subplots(figsize=(max(5.0, 1.4 * len(faults) + 2.0), 3.8 + (0.4 if stalled else 0.0)))
    width = 0.8 / max(len(metrics), 1)
    col = dict(zip(metrics, ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"]))
    for k, m in enumerate(metrics):
        xs = np.arange(len(faults)) + (k - (len(metrics) - 1) / 2) * width
        vals = np.array([_pct(ours.get((f, m), (None,))[0]) for f in faults])
        lo = np.array([_pct(ours.get((f, m), (None, None, None))[1]) for f in faults])
        hi = np.array([_pct(ours.get((f, m), (None, None, None))[2]) for f in faults])
        err = np.vstack([np.where(np.isfinite(lo), vals - lo, 0), np.where(np.isfinite(hi), hi - vals, 0)])
        bars = ax.bar(xs, np.nan_to_num(vals), width, color=col[m], label=AXIS_LABELS.get(m, m), yerr=err, capsize=3)
        for bar, f in zip(bars, faults):
            if f in stalled:
                bar.set_alpha(0.3)
                bar.set_hatch("//")
        pv = np.array([_pct(paper.get((f, m))) for f in faults])
        if np.isfinite(pv).any():
            ax.scatter(xs, pv, marker="D", color="black", s=22, zorder=3,
                       label="paper (Table 5)" if k == 0 else None)
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xticks(range(len(faults)), faults)
    for i, (tick, f) in enumerate(zip(ax.get_xticklabels(), faults)):
        if f in stalled:
            tick.set_color(STALLED_COLOUR)
            ax.annotate(stalled[f], xy=(i, 1.0), xycoords=("data", "axes fraction"), xytext=(0, -4),
                        textcoords="offset points", ha="center", va="top", fontsize=7, color=STALLED_COLOUR, zorder=5,
                        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": STALLED_COLOUR, "lw": 0.6})
    ax.set_xlabel("fault at inference")
    ax.set_ylabel("change against no fault [%]")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title(title)
    fig.tight_layout()
    return png_bytes(fig)


def _pct(x) -> float:
    return float("nan") if x is None else 100.0 * float(x)


def decision_time_figure(samples: dict[str, np.ndarray], paper_ms: dict[str, float], title: str) -> bytes:
    """ECDF of the time per decision (log axis), the paper's mean per method as a dashed line."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    col = colours(list(samples))
    for name, v in samples.items():
        v = v[np.isfinite(v) & (v > 0)]
        if v.size == 0:
            continue
        q = np.linspace(0, 1, min(ECDF_POINTS, v.size))
        ax.step(np.quantile(v, q), q, where="post", color=col[name], label=f"{name} (mean {v.mean():.2f} ms)")
        if name in paper_ms:
            ax.axvline(paper_ms[name], color=col[name], ls="--", lw=1, label=f"{name}, paper ({paper_ms[name]:g} ms)")
    ax.set_xscale("log")
    ax.set_xlabel("time per decision [ms]")
    ax.set_ylabel("cumulative share")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title(title)
    fig.tight_layout()
    return png_bytes(fig)


def loss_panels(curves: dict[str, pl.DataFrame], title: str) -> bytes:
    """Training losses per model version: one panel each, one line per logged loss (columns
    named `…loss…`; every numeric column where none is), over gradient steps."""
    fig, axes = _axes_grid(len(curves), 3)
    for ax, (name, df) in zip(axes, curves.items()):
        numeric = [c for c in df.columns if c != "step" and df[c].dtype.is_numeric()]
        losses = [c for c in numeric if "loss" in c] or numeric
        for c in losses:
            ax.plot(df["step"], df[c], lw=1.2, label=c)
        if not losses:
            _no_data(ax, "no losses logged")
        elif all((df[c].drop_nulls() > 0).all() for c in losses):
            ax.set_yscale("log")
        ax.set_title(name)
        ax.set_xlabel("gradient step")
        ax.set_ylabel("loss")
        ax.grid(alpha=0.3)
        if losses:
            ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return png_bytes(fig)


def state_distributions(transitions: pl.DataFrame, features: tuple[str, ...], units: dict[str, str],
                        title: str) -> bytes:
    """Histograms of each state feature (leader features only where there is a leader), the action and the reward."""
    plt = _pyplot()
    cols = list(features) + ["a", "r"]
    n = len(cols)
    ncols = 5
    nrows = int(np.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.0 * ncols, 2.4 * nrows))
    for ax, col in zip(np.ravel(axes), cols):
        values = transitions[col]
        if col in ("dd", "dv", "da"):  # the no-leader defaults would swamp the histogram
            values = values.filter(transitions["leader_id"].is_not_null())
        ax.hist(values.to_numpy(), bins=40, color="#3b6ea5")
        ax.set_title(f"{col} [{units.get(col, '')}]" if units.get(col) else col, fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in np.ravel(axes)[n:]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return png_bytes(fig)
