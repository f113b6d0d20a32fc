"""The promotion gate as a blocking check: the new CRR version becomes the champion only if it is
not worse than the current one on near-miss rates and collisions in the same SUMO runs; if it is
worse, the check fails and the experiments downstream do not run on it."""

import dagster as dg

from ilsg_assets.defs.resources import IlsgResource


@dg.asset_check(asset="crr_policy", blocking=True,
                description="Promotion gate: the new CRR is not worse than the champion on E1's safety metrics.")
def champion_gate(context: dg.AssetCheckExecutionContext, ilsg: IlsgResource, crr_policy: dict) -> dg.AssetCheckResult:
    from models.gate import GATE_METRICS, run_gate

    gate = run_gate(ilsg.root(), ilsg.get_profile(), crr_policy["version"], "champion")
    context.log.info(f"gate: {gate.reason}")
    rows = ["| version | " + " | ".join(GATE_METRICS) + " |", "|---" * (1 + len(GATE_METRICS)) + "|"]
    for r in gate.summary.iter_rows(named=True):
        rows.append(f"| {r['method']} | " + " | ".join(f"{r[m]:.4g}" for m in GATE_METRICS) + " |")
    return dg.AssetCheckResult(passed=gate.promoted, severity=dg.AssetCheckSeverity.ERROR, metadata={
        "candidate": gate.candidate, "incumbent": gate.incumbent or "none", "reason": gate.reason,
        "comparison": dg.MetadataValue.md("\n".join(rows)),
    })
