-- mpr_sweep: E2 mixed traffic — per method, volume and market penetration rate, CAVs and HDVs
-- apart (vehicles_class CAV or HDV), in the control zone: driving (reached share, zone travel time,
-- stopped share), the out-of-support share of the decisions and the share the safety law cut, safety and efficiency metrics with 95 %
-- t-intervals over seeds.
-- `drives` (CAV rows): whether the CAVs drive against MPR 0 of the same volume, where every vehicle
-- is IDM (`drives_against`); NULL for HDV rows — at MPR 1 the HDVs are the approach's turning
-- vehicles, another population with other travel times — and where there is no MPR 0 row. The
-- report judges all vehicles of each MPR and volume together against the same reference.
-- `law_drove` (CAV rows): the safety law cut more of their decisions than a policy may need to
-- drive on its own (drive_criteria.shield_max).
SELECT s.method, s.volume, s.mpr, CASE WHEN s.is_cav THEN 'CAV' ELSE 'HDV' END AS vehicles_class,
       ci.seeds, s.vehicles,
       CASE WHEN s.is_cav AND ref.method IS NOT NULL
            THEN drives_against(s.reached_line_share, s.travel_time_mean,
                                ref.reached_line_share, ref.travel_time_mean) END AS drives,
       CASE WHEN s.is_cav THEN law_drove(s.shield_share) END AS law_drove,
       s.reached_line_share, ci.reached_line_share_lo, ci.reached_line_share_hi, s.stopped_share, s.ood_share,
       s.shield_share,
       s.ttc_mean, ci.ttc_mean_lo, ci.ttc_mean_hi, s.ttc_cv,
       s.jerk_mean, s.jerk_cv, s.time_headway_mean, s.time_headway_cv,
       s.near_miss_2s, ci.near_miss_2s_lo, ci.near_miss_2s_hi, s.near_miss_05s, s.collisions,
       s.near_miss_2s_all_steps, s.emergency_braking, s.emergency_braking_share,
       s.travel_time_mean, ci.travel_time_mean_lo, ci.travel_time_mean_hi, s.travel_time_censored_share, s.stops_mean,
       s.throughput_veh_per_h, ci.throughput_veh_per_h_lo AS throughput_lo, ci.throughput_veh_per_h_hi AS throughput_hi
FROM evaluation_summaries s
LEFT JOIN evaluation_bounds ci USING (experiment, method, mpr, volume, variant, fault, is_cav)
LEFT JOIN evaluation_summaries ref
    ON ref.experiment = s.experiment AND ref.method = s.method AND ref.mpr = 0 AND NOT ref.is_cav
       AND ref.volume IS NOT DISTINCT FROM s.volume AND ref.variant IS NOT DISTINCT FROM s.variant
       AND ref.fault IS NOT DISTINCT FROM s.fault
WHERE s.experiment = 'e2_mixed_traffic'
ORDER BY s.method, s.volume, s.mpr, s.is_cav DESC;
