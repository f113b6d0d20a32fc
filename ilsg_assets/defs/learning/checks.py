"""The promotion gate as a blocking check: the new CRR version becomes the champion only if it
drives (its CAVs reach the stop line about as often and as fast as plain IDM's in the same runs),
has no collision and is not worse than the current champion on near-miss rates and collisions in
the same SUMO runs. The experiments evaluate the champion, so:
- refused while a champion exists: the check fails as a warning, the champion stays, and the
  experiments run on it (the UI shows the failed check with both versions' metrics);
- refused with no champion at all (the first CRR collides): the check fails as an error and
  blocks everything downstream — no experiment runs without a safe champion."""

import dagster as dg

from ilsg_assets.defs.resources import IlsgResource


@dg.asset_check(asset="crr_policy", blocking=True,
                description="Promotion gate: the new CRR drives like IDM and is not worse than the champion on "
                            "E1's safety metrics.")
def champion_gate(context: dg.AssetCheckExecutionContext, ilsg: IlsgResource, crr_policy: dict) -> dg.AssetCheckResult:
    from models.gate import DRIVING_METRICS, GATE_METRICS, run_gate

    gate = run_gate(ilsg.root(), ilsg.get_profile(), crr_policy["version"], "champion")
    champion = gate.candidate if gate.promoted else gate.incumbent
    context.log.info(f"gate: {gate.reason}; champion {champion}")
    shown = (*DRIVING_METRICS, *GATE_METRICS)
    rows = ["| version | " + " | ".join(shown) + " |", "|---" * (1 + len(shown)) + "|"]
    for r in gate.summary.iter_rows(named=True):
        rows.append(f"| {r['method']} | " + " | ".join("–" if r[m] is None else f"{r[m]:.4g}" for m in shown) + " |")
    severity = dg.AssetCheckSeverity.ERROR if champion is None else dg.AssetCheckSeverity.WARN
    return dg.AssetCheckResult(passed=gate.promoted, severity=severity, metadata={
        "candidate": gate.candidate, "incumbent": gate.incumbent or "none", "reason": gate.reason,
        "champion": champion or "none",
        "comparison": dg.MetadataValue.md("\n".join(rows)),
    })
