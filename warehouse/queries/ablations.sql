-- ablations: E3 (ablated MDPs) and E4 (reward weights) — per variant, the retrained CRR's version,
-- its MDP variant and weights, and the controlled vehicles' metrics with 95 % t-intervals over seeds.
WITH ci AS (
    SELECT experiment, method, variant,
           max(n) AS seeds,
           max(lo) FILTER (metric = 'ttc_mean') AS ttc_mean_lo,
           max(hi) FILTER (metric = 'ttc_mean') AS ttc_mean_hi,
           max(lo) FILTER (metric = 'jerk_mean') AS jerk_mean_lo,
           max(hi) FILTER (metric = 'jerk_mean') AS jerk_mean_hi,
           max(lo) FILTER (metric = 'travel_time_mean') AS travel_time_mean_lo,
           max(hi) FILTER (metric = 'travel_time_mean') AS travel_time_mean_hi
    FROM evaluation_intervals
    WHERE experiment IN ('e3_ablations', 'e4_reward_weights') AND is_cav
    GROUP BY ALL
)
SELECT s.experiment, s.variant, s.method, m.model_version, m.mdp_variant, m.w1, m.w2, m.w3, ci.seeds,
       s.ttc_mean, ci.ttc_mean_lo, ci.ttc_mean_hi, s.ttc_cv,
       s.jerk_mean, ci.jerk_mean_lo, ci.jerk_mean_hi, s.jerk_cv,
       s.time_headway_mean, s.near_miss_2s, s.near_miss_05s, s.collisions,
       s.travel_time_mean, ci.travel_time_mean_lo, ci.travel_time_mean_hi, s.stops_mean
FROM evaluation_summaries s
LEFT JOIN ci USING (experiment, method, variant)
LEFT JOIN evaluation_models m ON m.experiment = s.experiment AND m.method = s.method AND m.variant = s.variant
WHERE s.experiment IN ('e3_ablations', 'e4_reward_weights') AND s.is_cav
ORDER BY s.experiment, s.variant, s.method;
