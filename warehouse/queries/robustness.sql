-- robustness: E5, the paper's Table 5 — the champion under each communication fault (none, V2V
-- loss, V2I loss, delay, packet loss, sensor noise): the controlled vehicles' driving (reached share,
-- zone travel time), out-of-support share, the share the safety law cut and safety metrics.
-- `drives`: whether its CAVs drive against the same method without fault (`drives_against`: where
-- false, its TTC and jerk are those of vehicles that stall or creep, not a gain; false where a share
-- or travel time is missing, as `ilsg drive-check` fails it; NULL where there is no fault-free row
-- of the same demand to judge it against, as the report leaves it unjudged). `law_drove`: the
-- safety law cut more of its decisions than a policy may need to drive on its own (`law_drove`,
-- drive_criteria.shield_max): its TTC and headway are partly the law's.
SELECT s.fault, s.method, f.config AS fault_config, ci.seeds,
       CASE WHEN ref.method IS NOT NULL THEN drives_against(s.reached_line_share, s.travel_time_mean,
                                                            ref.reached_line_share, ref.travel_time_mean) END AS drives,
       law_drove(s.shield_share) AS law_drove,
       s.reached_line_share, ci.reached_line_share_lo, ci.reached_line_share_hi, s.stopped_share,
       s.ood_share, ci.ood_share_lo, ci.ood_share_hi, s.shield_share, ci.shield_share_lo, ci.shield_share_hi,
       s.ttc_mean, ci.ttc_mean_lo, ci.ttc_mean_hi, s.ttc_cv, s.jerk_mean, s.jerk_cv,
       s.time_headway_mean, s.near_miss_2s, ci.near_miss_2s_lo, ci.near_miss_2s_hi,
       s.near_miss_05s, s.near_miss_2s_all_steps, s.collisions, s.emergency_braking,
       s.emergency_braking_share,
       s.travel_time_mean, ci.travel_time_mean_lo, ci.travel_time_mean_hi, s.travel_time_censored_share
FROM evaluation_summaries s
LEFT JOIN evaluation_bounds ci USING (experiment, method, mpr, volume, variant, fault, is_cav)
LEFT JOIN evaluation_faults f ON f.experiment = s.experiment AND f.fault = s.fault
LEFT JOIN evaluation_summaries ref
    ON ref.experiment = s.experiment AND ref.method = s.method AND ref.fault = 'none' AND ref.is_cav
       AND ref.mpr IS NOT DISTINCT FROM s.mpr AND ref.volume IS NOT DISTINCT FROM s.volume
       AND ref.variant IS NOT DISTINCT FROM s.variant
WHERE s.experiment = 'e5_robustness' AND s.is_cav
ORDER BY s.fault = 'none' DESC, s.fault, s.method;
