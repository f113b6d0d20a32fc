-- Views over the tables: confidence intervals over seeds (lineage is in 95_lineage.sql).

-- 95 % t-intervals over seeds of the per-episode metrics, one row per summary row and metric:
-- n episodes (seeds) with the metric defined, their mean and standard deviation, and
-- mean ± t(0.975, n−1)·sd/√n. Null bounds when n < 2.
CREATE OR REPLACE VIEW evaluation_intervals AS
WITH long AS (
    UNPIVOT (
        SELECT experiment, method, mpr, volume, variant, fault, is_cav,
               ttc_mean::DOUBLE AS ttc_mean, jerk_mean::DOUBLE AS jerk_mean,
               time_headway_mean::DOUBLE AS time_headway_mean, near_miss_2s::DOUBLE AS near_miss_2s,
               near_miss_05s::DOUBLE AS near_miss_05s, collisions::DOUBLE AS collisions,
               emergency_braking::DOUBLE AS emergency_braking, emergency_braking_share::DOUBLE AS emergency_braking_share,
               travel_time_mean::DOUBLE AS travel_time_mean,
               stops_mean::DOUBLE AS stops_mean, throughput_veh_per_h::DOUBLE AS throughput_veh_per_h,
               reached_line_share::DOUBLE AS reached_line_share, stopped_share::DOUBLE AS stopped_share,
               ood_share::DOUBLE AS ood_share,
               shield_share::DOUBLE AS shield_share, near_miss_2s_all_steps::DOUBLE AS near_miss_2s_all_steps
        FROM evaluation_episodes
    )
    ON ttc_mean, jerk_mean, time_headway_mean, near_miss_2s, near_miss_05s, collisions, emergency_braking,
       emergency_braking_share,
       travel_time_mean, stops_mean, throughput_veh_per_h, reached_line_share, stopped_share, ood_share,
       shield_share, near_miss_2s_all_steps
    INTO NAME metric VALUE value
), g AS (
    SELECT experiment, method, mpr, volume, variant, fault, is_cav, metric,
           count(value) AS n, avg(value) AS mean, stddev_samp(value) AS sd
    FROM long
    GROUP BY ALL
)
-- Clipped to the metric's range (`metric_range`), as in the report: every metric here is
-- non-negative, and a share's upper bound is at most 1. (greatest/least skip a NULL, so the
-- bounds are NULL by CASE where there is no half-width: one seed.)
SELECT g.*,
       CASE WHEN t.t IS NOT NULL AND g.sd IS NOT NULL
            THEN greatest(g.mean - t.t * g.sd / sqrt(g.n), coalesce(r.lower, 0)) END AS lo,
       CASE WHEN t.t IS NOT NULL AND g.sd IS NOT NULL
            THEN least(g.mean + t.t * g.sd / sqrt(g.n), coalesce(r.upper, 'infinity'::DOUBLE)) END AS hi
FROM g ASOF LEFT JOIN student_t_975 t ON g.n - 1 >= t.df
LEFT JOIN metric_range r USING (metric);

-- The same bounds side by side, one row per summary row: <metric>_lo, <metric>_hi and the number
-- of seeds, for the canned queries to join on the summary's keys.
CREATE OR REPLACE VIEW evaluation_bounds AS
SELECT *
FROM (PIVOT (SELECT experiment, method, mpr, volume, variant, fault, is_cav, metric, lo, hi FROM evaluation_intervals)
      ON metric IN ('ttc_mean', 'jerk_mean', 'time_headway_mean', 'near_miss_2s', 'near_miss_05s', 'collisions',
                    'emergency_braking', 'emergency_braking_share', 'travel_time_mean', 'stops_mean', 'throughput_veh_per_h',
                    'reached_line_share', 'stopped_share', 'ood_share', 'shield_share',
                    'near_miss_2s_all_steps')
      USING max(lo) AS lo, max(hi) AS hi
      GROUP BY experiment, method, mpr, volume, variant, fault, is_cav)
JOIN (SELECT experiment, method, mpr, volume, variant, fault, is_cav, max(n) AS seeds
      FROM evaluation_intervals GROUP BY ALL)
USING (experiment, method, mpr, volume, variant, fault, is_cav);
