-- ablations: E3 (ablated MDPs) and E4 (reward weights) — per variant, the retrained CRR's version,
-- its MDP variant and weights, and the controlled vehicles' metrics in the control zone (driving,
-- out-of-support share, the share the safety law cut, safety) with 95 % t-intervals over seeds.
-- `drives`: whether its CAVs drive against the experiment's reference variant on the same demand
-- (E3's `full`; E4's cell (1, 1), the full MDP with weights 1, 1, 1), by `drives_against`; NULL
-- where there is no reference row, as the report leaves it unjudged. `law_drove`: the safety law
-- cut more of its decisions than a policy may need to drive on its own (drive_criteria.shield_max).
SELECT s.experiment, s.variant, s.method, m.model_version, m.mdp_variant, m.w1, m.w2, m.w3, ci.seeds,
       CASE WHEN ref.method IS NOT NULL THEN drives_against(s.reached_line_share, s.travel_time_mean,
                                                            ref.reached_line_share, ref.travel_time_mean) END AS drives,
       law_drove(s.shield_share) AS law_drove,
       s.reached_line_share, ci.reached_line_share_lo, ci.reached_line_share_hi, s.stopped_share,
       s.ood_share, ci.ood_share_lo, ci.ood_share_hi, s.shield_share, ci.shield_share_lo, ci.shield_share_hi,
       s.ttc_mean, ci.ttc_mean_lo, ci.ttc_mean_hi, s.ttc_cv,
       s.jerk_mean, ci.jerk_mean_lo, ci.jerk_mean_hi, s.jerk_cv,
       s.time_headway_mean, s.near_miss_2s, s.near_miss_05s, s.collisions,
       s.near_miss_2s_all_steps, s.emergency_braking, s.emergency_braking_share,
       s.travel_time_mean, ci.travel_time_mean_lo, ci.travel_time_mean_hi, s.travel_time_censored_share, s.stops_mean
FROM evaluation_summaries s
LEFT JOIN evaluation_bounds ci USING (experiment, method, mpr, volume, variant, fault, is_cav)
LEFT JOIN evaluation_models m ON m.experiment = s.experiment AND m.method = s.method AND m.variant = s.variant
LEFT JOIN (SELECT rs.* FROM evaluation_summaries rs
           JOIN evaluation_models rm ON rm.experiment = rs.experiment AND rm.method = rs.method
                                    AND rm.variant = rs.variant
           WHERE rs.is_cav AND ((rs.experiment = 'e3_ablations' AND rs.variant = 'full')
                                OR (rs.experiment = 'e4_reward_weights' AND rm.mdp_variant = 'full'
                                    AND rm.w1 = 1 AND rm.w2 = 1 AND rm.w3 = 1))) ref
    ON ref.experiment = s.experiment AND ref.method = s.method AND ref.mpr IS NOT DISTINCT FROM s.mpr
       AND ref.volume IS NOT DISTINCT FROM s.volume AND ref.fault IS NOT DISTINCT FROM s.fault
WHERE s.experiment IN ('e3_ablations', 'e4_reward_weights') AND s.is_cav
ORDER BY s.experiment, s.variant, s.method;
