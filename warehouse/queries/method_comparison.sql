-- method_comparison: E1, the paper's Table 4 — one row per method (crr, bc, bcq, td3, mpc, glosa,
-- idm; E1 runs one scenario, MPR 1 at medium volume) for the controlled vehicles in the control zone:
-- whether they drive (reached_line_share, stopped_share, zone travel time with its censored share,
-- stops per vehicle), the out-of-support share of the decisions and the share the safety law cut
-- (shield_share), TTC, jerk and time-headway mean/std/CV, near-miss rates (TTC < 2 s, < 0.5 s, over
-- the steps where TTC is defined, and over all steps) and collisions, with 95 % t-intervals over
-- seeds (_lo, _hi) from the per-episode values.
SELECT s.method, s.mpr, s.volume, ci.seeds, s.vehicles,
       s.reached_line_share, ci.reached_line_share_lo, ci.reached_line_share_hi,
       s.travel_time_mean, ci.travel_time_mean_lo, ci.travel_time_mean_hi, s.travel_time_censored_share,
       s.stopped_share, s.ood_share, ci.ood_share_lo, ci.ood_share_hi,
       s.shield_share, ci.shield_share_lo, ci.shield_share_hi, s.stops_mean, ci.stops_mean_lo, ci.stops_mean_hi,
       s.ttc_mean, ci.ttc_mean_lo, ci.ttc_mean_hi, s.ttc_std, s.ttc_cv,
       s.jerk_mean, ci.jerk_mean_lo, ci.jerk_mean_hi, s.jerk_std, s.jerk_cv,
       s.time_headway_mean, ci.time_headway_mean_lo, ci.time_headway_mean_hi, s.time_headway_std, s.time_headway_cv,
       s.ttc_cap_share, s.time_headway_cap_share,
       s.near_miss_2s, ci.near_miss_2s_lo, ci.near_miss_2s_hi,
       s.near_miss_05s, ci.near_miss_05s_lo, ci.near_miss_05s_hi,
       s.near_miss_2s_all_steps, s.near_miss_05s_all_steps,
       s.collisions, ci.collisions_lo AS collisions_per_episode_lo, ci.collisions_hi AS collisions_per_episode_hi,
       s.emergency_braking, s.emergency_braking_share, ci.emergency_braking_share_lo, ci.emergency_braking_share_hi,
       s.entered, s.eligible, s.reached,
       s.throughput_veh_per_h, s.ms_per_decision
FROM evaluation_summaries s
LEFT JOIN evaluation_bounds ci USING (experiment, method, mpr, volume, variant, fault, is_cav)
WHERE s.experiment = 'e1_methods' AND s.is_cav
ORDER BY coalesce(list_position(['crr', 'bc', 'bcq', 'td3', 'mpc', 'glosa', 'idm'], s.method), 99), s.method,
         s.mpr, s.volume;
