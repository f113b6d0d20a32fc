"""The promotion gate as one procedure (used by `ilsg models promote` and the `champion_gate`
asset check): evaluate the candidate, the alias's holder and plain IDM in the same SUMO runs —
E1's setting, MPR 1, medium volume, the profile's seeds, the candidate's control zone — and move
the alias only if the candidate drives (its CAVs reach the stop line about as often and as fast
as IDM's: `registry.driving_shortfalls`) and is not worse than the holder on the safety metrics
(near-miss rates, collisions) of the controlled vehicles."""

from __future__ import annotations

from dataclasses import dataclass

import polars as pl

from models.registry import DRIVING_METRICS, GATE_METRICS, Registry, RegistryError
from pipelines.evaluation.runs import base_scenario, evaluate, scenario_grid

from pipelines.paths import DataRoot
from pipelines.profiles import Profile

__all__ = ["DRIVING_METRICS", "GATE_METRICS", "GateResult", "run_gate", "REFERENCE"]

#: The label of plain IDM in the gate's runs: the reference a candidate must drive like.
REFERENCE = "idm"


@dataclass
class GateResult:
    promoted: bool
    reason: str
    candidate: str
    incumbent: str | None
    #: One row per evaluated version and for IDM (CAVs only), as `metrics.summarize` gives it.
    summary: pl.DataFrame

    def table(self) -> str:
        """The comparison the gate decided on, as Markdown: driving against IDM, safety against the holder."""
        shown = (*DRIVING_METRICS, *GATE_METRICS)
        rows = ["| method | " + " | ".join(shown) + " |", "|---" * (1 + len(shown)) + "|"]
        for r in self.summary.iter_rows(named=True):
            rows.append(f"| {r['method']} | " + " | ".join("–" if r.get(m) is None else f"{r[m]:.4g}" for m in shown)
                        + " |")
        return "\n".join(rows)


def run_gate(root: DataRoot, profile: Profile, version: str, alias: str = "champion",
             seeds: int | None = None) -> GateResult:
    reg = Registry(root)
    card = reg.card(version)
    current = reg.aliases().get(alias)
    if current == version:
        return GateResult(True, f"{version} already holds {alias}", version, current, pl.DataFrame())
    methods = {version: f"policy:{version}", REFERENCE: "idm"}
    if current:  # (holding the alias already returned above)
        methods[current] = f"policy:{current}"
    zone = (card.get("control_zone") or {}).get("start_m")
    result = evaluate(scenario_grid(methods, [1.0], ["medium"], seeds or profile.eval_seeds,
                                    base_scenario(profile, zone)), root, workers=profile.eval_workers)
    summary = result.summary(["method", "is_cav"]).filter(pl.col("is_cav")).sort("method")
    rows = {r["method"]: r for r in summary.iter_rows(named=True)}
    if version not in rows:
        raise RegistryError(f"gate for {version}: its evaluation has no CAV steps (no controlled vehicle "
                            f"entered in {profile.eval_duration_s:g} s); cannot judge it")
    incumbent = current if current in rows else None
    ok, why = reg.promote(version, alias, rows[version], rows.get(incumbent) if incumbent else None,
                          idm=rows.get(REFERENCE), evaluated_holder=current)
    return GateResult(ok, why, version, current, summary)
