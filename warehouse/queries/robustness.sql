-- robustness: E5, the paper's Table 5 — the champion under each communication fault (none, V2V
-- loss, V2I loss, delay, packet loss, sensor noise): the controlled vehicles' safety metrics.
WITH ci AS (
    SELECT method, fault,
           max(n) AS seeds,
           max(lo) FILTER (metric = 'ttc_mean') AS ttc_mean_lo,
           max(hi) FILTER (metric = 'ttc_mean') AS ttc_mean_hi,
           max(lo) FILTER (metric = 'near_miss_2s') AS near_miss_2s_lo,
           max(hi) FILTER (metric = 'near_miss_2s') AS near_miss_2s_hi
    FROM evaluation_intervals
    WHERE experiment = 'e5_robustness' AND is_cav
    GROUP BY ALL
)
SELECT s.fault, s.method, f.config AS fault_config, ci.seeds,
       s.ttc_mean, ci.ttc_mean_lo, ci.ttc_mean_hi, s.ttc_cv, s.jerk_mean, s.jerk_cv,
       s.time_headway_mean, s.near_miss_2s, ci.near_miss_2s_lo, ci.near_miss_2s_hi,
       s.near_miss_05s, s.collisions, s.emergency_braking, s.travel_time_mean
FROM evaluation_summaries s
LEFT JOIN ci USING (method, fault)
LEFT JOIN evaluation_faults f ON f.experiment = s.experiment AND f.fault = s.fault
WHERE s.experiment = 'e5_robustness' AND s.is_cav
ORDER BY s.fault = 'none' DESC, s.fault, s.method;
