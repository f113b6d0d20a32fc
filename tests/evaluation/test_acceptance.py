"""`ilsg drive-check`'s criteria on E1 tables built by hand: a policy passes only when it drives
like IDM on its own, and each criterion fails the policy it describes."""

import polars as pl
import pytest

from pipelines.evaluation import acceptance as A

IDM = {"method": "idm", "reached_line_share": 1.0, "travel_time_mean": 37.0, "collisions": 0, "ood_share": 0.0,
       "shield_share": 0.0, "jerk_mean": 0.26, "near_miss_2s": 0.09}


def _table(**changes: dict) -> pl.DataFrame:
    """E1 with every learned method driving as IDM does, but for `changes` (method → columns)."""
    good = {**IDM, "ood_share": 0.005, "shield_share": 0.02, "jerk_mean": 0.17, "near_miss_2s": 0.07}
    rows = [IDM] + [{**good, "method": m, **changes.get(m, {})} for m in A.LEARNED]
    return pl.DataFrame(rows)


def _failed(checks, method):
    return [c["criterion"] for c in checks[method] if not c["passed"]]


def test_policies_that_drive_like_idm_on_their_own_pass():
    checks = A.drive_checks(_table())
    assert A.passed(checks) and set(checks) == set(A.LEARNED)
    assert "PASS" in A.render(checks) and "FAIL" not in A.render(checks)


@pytest.mark.parametrize("method,change,criterion", [
    ("bc", {"reached_line_share": 0.5}, "reached_line_share"),
    ("bcq", {"travel_time_mean": 60.0}, "zone travel time vs IDM"),  # creeps
    ("crr", {"collisions": 1}, "collisions"),
    ("crr", {"ood_share": 0.2}, "ood_share"),
    ("crr", {"jerk_mean": 0.3}, "jerk_mean vs IDM"),
    # Floors it and lets the safety law brake at every queue: its TTC is the law's.
    ("td3", {"shield_share": 0.7}, "shield_share"),
    ("bc", {"shield_share": None}, "shield_share"),  # a missing value fails
])
def test_each_criterion_fails_the_policy_it_describes(method, change, criterion):
    checks = A.drive_checks(_table(**{method: change}))
    assert not A.passed(checks) and criterion in _failed(checks, method)
    assert all(not _failed(checks, m) for m in A.LEARNED if m != method)
    assert f"{method:>4}: FAIL" in A.render(checks)


def test_a_policy_at_the_shield_limit_passes_and_one_above_it_fails():
    assert A.SHIELD_MAX <= 0.1
    checks = A.drive_checks(_table(td3={"shield_share": A.SHIELD_MAX}))
    assert A.passed(checks)  # at the limit passes; above it fails
    assert not A.passed(A.drive_checks(_table(td3={"shield_share": A.SHIELD_MAX + 1e-6})))


def test_without_an_idm_row_there_is_nothing_to_compare_with():
    with pytest.raises(ValueError, match="no `idm` row"):
        A.drive_checks(_table().filter(pl.col("method") != "idm"))


def test_drives_holds_any_row_to_the_reached_and_travel_time_criteria_against_its_reference():
    ref = {"reached_line_share": 1.0, "travel_time_mean": 40.0}
    assert A.drives({"reached_line_share": 0.98, "travel_time_mean": 50.0}, ref)  # within 2 points and 1.25x
    assert not A.drives({"reached_line_share": 0.97, "travel_time_mean": 40.0}, ref)  # 3 points below
    assert not A.drives({"reached_line_share": 1.0, "travel_time_mean": 50.1}, ref)  # creeps
    assert not A.drives({"reached_line_share": 0.94, "travel_time_mean": 40.0}, {**ref, "reached_line_share": 0.95})
    assert not A.drives({"reached_line_share": None, "travel_time_mean": 40.0}, ref)  # no CAV judged: not a pass
    # The same verdict as drive-check's three driving criteria on the same row.
    row = {"reached_line_share": 0.97, "travel_time_mean": 45.0}
    checks = A.drive_checks(_table(crr=row))["crr"][:3]
    assert A.drives(row, IDM) == all(c["passed"] for c in checks)


@pytest.mark.parametrize("candidate", [
    {"reached_line_share": 1.0, "travel_time_mean": 38.0, "shield_share": 0.02},  # drives
    {"reached_line_share": 1.0, "travel_time_mean": 1.3 * 37.0, "shield_share": 0.02},  # creeps (the gate took it at 1.5x)
    {"reached_line_share": 0.97, "travel_time_mean": 38.0, "shield_share": 0.02},  # 3 points below IDM
    {"reached_line_share": 0.94, "travel_time_mean": 38.0, "shield_share": 0.02},  # below 95 %
    {"reached_line_share": 1.0, "travel_time_mean": None, "shield_share": 0.02},
    {"reached_line_share": 1.0, "travel_time_mean": 38.0, "shield_share": 0.2},  # the law drove
])
@pytest.mark.parametrize("idm", [IDM, {**IDM, "reached_line_share": 0.94}])
def test_the_promotion_gate_and_drive_check_judge_driving_alike(candidate, idm):
    """One definition (`pipelines.driving_criteria`): what the gate refuses as not driving is what
    drive-check fails on its driving criteria, and the other way round."""
    from models.registry import driving_shortfalls

    row = {**IDM, "ood_share": 0.005, "jerk_mean": 0.17, "near_miss_2s": 0.07, **candidate, "method": "bc"}
    checks = A.drive_checks(pl.DataFrame([{**idm, "method": "idm"}] + [
        {**row, "method": m} for m in A.LEARNED]))
    driving = ("reached_line_share", "reached_line_share vs IDM", "zone travel time vs IDM", "shield_share")
    drive_check_ok = all(c["passed"] for c in checks["bc"] if c["criterion"] in driving)
    assert (not driving_shortfalls(row, idm)) == drive_check_ok
    assert drive_check_ok == (A.drives(row, idm) and A.within_shield_limit(row["shield_share"]))
