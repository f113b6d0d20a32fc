-- decision_time: E6 — milliseconds per decision of each method (CRR against MPC), one state at a
-- time: mean, spread and tail percentiles, and the decisions per second that implies.
SELECT experiment, method, count(*) AS decisions,
       avg(time_ms) AS mean_ms, stddev_samp(time_ms) AS std_ms,
       quantile_cont(time_ms, 0.5) AS p50_ms, quantile_cont(time_ms, 0.95) AS p95_ms,
       quantile_cont(time_ms, 0.99) AS p99_ms, max(time_ms) AS max_ms,
       1000.0 / avg(time_ms) AS decisions_per_s
FROM decision_times
GROUP BY experiment, method
ORDER BY experiment, mean_ms;
