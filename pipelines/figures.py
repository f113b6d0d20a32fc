"""Figures people would rather look at than read: PNG bytes, saved beside reports and embedded in metadata."""

from __future__ import annotations

import base64
import io

import numpy as np
import polars as pl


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
