-- mpr_sweep: E2 mixed traffic — per method, volume and market penetration rate, CAVs and HDVs
-- apart (vehicles_class CAV or HDV), in the control zone: driving (reached share, zone travel time,
-- stopped share), the out-of-support share of the decisions and the share the safety law cut, safety and efficiency metrics with 95 %
-- t-intervals over seeds.
SELECT s.method, s.volume, s.mpr, CASE WHEN s.is_cav THEN 'CAV' ELSE 'HDV' END AS vehicles_class,
       ci.seeds, s.vehicles,
       s.reached_line_share, ci.reached_line_share_lo, ci.reached_line_share_hi, s.stopped_share, s.ood_share,
       s.shield_share,
       s.ttc_mean, ci.ttc_mean_lo, ci.ttc_mean_hi, s.ttc_cv,
       s.jerk_mean, s.jerk_cv, s.time_headway_mean, s.time_headway_cv,
       s.near_miss_2s, ci.near_miss_2s_lo, ci.near_miss_2s_hi, s.near_miss_05s, s.collisions,
       s.near_miss_2s_all_steps,
       s.travel_time_mean, ci.travel_time_mean_lo, ci.travel_time_mean_hi, s.travel_time_censored_share, s.stops_mean,
       s.throughput_veh_per_h, ci.throughput_veh_per_h_lo AS throughput_lo, ci.throughput_veh_per_h_hi AS throughput_hi
FROM evaluation_summaries s
LEFT JOIN evaluation_bounds ci USING (experiment, method, mpr, volume, variant, fault, is_cav)
WHERE s.experiment = 'e2_mixed_traffic'
ORDER BY s.method, s.volume, s.mpr, s.is_cav DESC;
