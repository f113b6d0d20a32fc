"""The paper's own numbers, shown beside ours for reference (never used to compute anything).

Source: Shi et al., "Learning to drive from naturalistic trajectories: Offline reinforcement
learning for safe speed guidance at signalized intersections", section 5
(`shared/paper/speed-guidance-crr.txt`). Values are transcribed as printed; the only change
is that the near-miss rates, printed as percentages, are stored as fractions (30.25 % →
0.3025) because `pipelines.metrics` defines them as shares. Column names are ours
(`pipelines.metrics`): TH is `time_headway`.

The paper's setup differs from ours (the real CitySim drone data, its own SUMO network and
demand, SUMO 1.21), so the values are a reference point, not a target to match.
"""

from __future__ import annotations

#: Table 4, "Mean, Standard Deviation, Coefficient of Variation, and near-miss rate" (§5.2.1).
#: The paper has no IDM row and reports neither collisions nor travel time there.
PAPER_TABLE4: dict[str, dict[str, float]] = {
    "bc": {"ttc_mean": 9.325, "ttc_std": 10.738, "ttc_cv": 1.15,
           "jerk_mean": 2.585, "jerk_std": 2.798, "jerk_cv": 1.08,
           "time_headway_mean": 4.036, "time_headway_std": 7.749, "time_headway_cv": 1.92,
           "near_miss_2s": 0.3025, "near_miss_05s": 0.1282},
    "bcq": {"ttc_mean": 7.679, "ttc_std": 9.608, "ttc_cv": 1.25,
            "jerk_mean": 2.046, "jerk_std": 2.277, "jerk_cv": 1.11,
            "time_headway_mean": 5.810, "time_headway_std": 6.587, "time_headway_cv": 1.13,
            "near_miss_2s": 0.3190, "near_miss_05s": 0.0860},
    "crr": {"ttc_mean": 7.046, "ttc_std": 10.243, "ttc_cv": 1.45,
            "jerk_mean": 0.602, "jerk_std": 0.964, "jerk_cv": 1.60,
            "time_headway_mean": 1.728, "time_headway_std": 2.342, "time_headway_cv": 1.36,
            "near_miss_2s": 0.4943, "near_miss_05s": 0.1470},
    "glosa": {"ttc_mean": 1.873, "ttc_std": 4.420, "ttc_cv": 2.36,
              "jerk_mean": 1.168, "jerk_std": 1.971, "jerk_cv": 1.69,
              "time_headway_mean": 2.802, "time_headway_std": 5.681, "time_headway_cv": 2.03,
              "near_miss_2s": 0.8317, "near_miss_05s": 0.3376},
    "mpc": {"ttc_mean": 5.601, "ttc_std": 8.725, "ttc_cv": 1.56,
            "jerk_mean": 0.693, "jerk_std": 1.199, "jerk_cv": 1.73,
            "time_headway_mean": 1.898, "time_headway_std": 3.203, "time_headway_cv": 1.69,
            "near_miss_2s": 0.5286, "near_miss_05s": 0.1837},
    "td3": {"ttc_mean": 6.370, "ttc_std": 10.907, "ttc_cv": 1.71,
            "jerk_mean": 0.349, "jerk_std": 0.717, "jerk_cv": 2.05,
            "time_headway_mean": 1.550, "time_headway_std": 1.841, "time_headway_cv": 1.19,
            "near_miss_2s": 0.6008, "near_miss_05s": 0.1572},
}

#: Table 5, "Safety metrics under communication loss" (§5.4.2), keyed by our FaultConfig names:
#: "CRR without SPaT" is V2I loss (SPaT replaced by its defaults), "CRR without V2V" is V2V loss.
PAPER_TABLE5: dict[str, dict[str, float | str]] = {
    "none": {"scenario": "Original CRR", "ttc_mean": 7.046, "jerk_mean": 0.602, "time_headway_mean": 1.728},
    "v2i_loss": {"scenario": "CRR without SPaT", "ttc_mean": 7.739, "jerk_mean": 0.499, "time_headway_mean": 1.629},
    "v2v_loss": {"scenario": "CRR without V2V", "ttc_mean": 7.299, "jerk_mean": 0.563, "time_headway_mean": 1.646},
}

#: Per-decision time over 10,000 sampled decisions (§5.2.1 and §6): CRR 0.0097 s, MPC 0.0399 s.
PAPER_DECISION_TIME_MS: dict[str, float] = {"crr": 9.7, "mpc": 39.9}

#: The paper's text quotes CRR figures that differ from its own Table 4 (abstract and §5.2.1:
#: mean TTC 8.53 s against 2.75 s for the rule-based method, jerk 0.58 against 1.17 m/s³,
#: time headway 1.68 s); we compare with the table and say so in the report.
PAPER_TEXT_CRR = {"ttc_mean": 8.53, "jerk_mean": 0.58, "time_headway_mean": 1.68}
PAPER_TEXT_RULE_BASED = {"ttc_mean": 2.75, "jerk_mean": 1.17}
