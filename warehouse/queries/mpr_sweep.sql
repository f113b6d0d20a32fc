-- mpr_sweep: E2 mixed traffic — per method, volume and market penetration rate, CAVs and HDVs
-- apart (vehicles_class CAV or HDV): safety and efficiency metrics with 95 % t-intervals over seeds.
WITH ci AS (
    SELECT method, mpr, volume, is_cav,
           max(n) AS seeds,
           max(lo) FILTER (metric = 'ttc_mean') AS ttc_mean_lo,
           max(hi) FILTER (metric = 'ttc_mean') AS ttc_mean_hi,
           max(lo) FILTER (metric = 'near_miss_2s') AS near_miss_2s_lo,
           max(hi) FILTER (metric = 'near_miss_2s') AS near_miss_2s_hi,
           max(lo) FILTER (metric = 'travel_time_mean') AS travel_time_mean_lo,
           max(hi) FILTER (metric = 'travel_time_mean') AS travel_time_mean_hi,
           max(lo) FILTER (metric = 'throughput_veh_per_h') AS throughput_lo,
           max(hi) FILTER (metric = 'throughput_veh_per_h') AS throughput_hi
    FROM evaluation_intervals
    WHERE experiment = 'e2_mixed_traffic'
    GROUP BY ALL
)
SELECT s.method, s.volume, s.mpr, CASE WHEN s.is_cav THEN 'CAV' ELSE 'HDV' END AS vehicles_class,
       ci.seeds, s.vehicles,
       s.ttc_mean, ci.ttc_mean_lo, ci.ttc_mean_hi, s.ttc_cv,
       s.jerk_mean, s.jerk_cv, s.time_headway_mean, s.time_headway_cv,
       s.near_miss_2s, ci.near_miss_2s_lo, ci.near_miss_2s_hi, s.near_miss_05s, s.collisions,
       s.travel_time_mean, ci.travel_time_mean_lo, ci.travel_time_mean_hi, s.stops_mean,
       s.throughput_veh_per_h, ci.throughput_lo, ci.throughput_hi
FROM evaluation_summaries s
LEFT JOIN ci USING (method, mpr, volume, is_cav)
WHERE s.experiment = 'e2_mixed_traffic'
ORDER BY s.method, s.volume, s.mpr, s.is_cav DESC;
