"""The promotion gate's verdict as a check on the `champion` asset: passed when the new CRR became
the champion; a warning, with the metrics it was decided on, when it was refused and the previous
champion stays (the experiments then run on that one). With no champion at all the `champion`
asset itself fails and blocks everything downstream: no experiment runs without a safe champion."""

import dagster as dg


@dg.asset_check(asset="champion", description="The new CRR drove like IDM and was not worse than the champion "
                                              "on E1's safety metrics, so it became the champion.")
def champion_gate(champion: dict) -> dg.AssetCheckResult:
    return dg.AssetCheckResult(passed=bool(champion["promoted"]), severity=dg.AssetCheckSeverity.WARN, metadata={
        "candidate": champion["candidate"], "champion": champion["version"], "reason": champion["reason"],
        "previous": champion.get("previous") or "none"})
