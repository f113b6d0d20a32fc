-- Views over the tables: confidence intervals over seeds, and lineage.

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
               emergency_braking::DOUBLE AS emergency_braking, travel_time_mean::DOUBLE AS travel_time_mean,
               stops_mean::DOUBLE AS stops_mean, throughput_veh_per_h::DOUBLE AS throughput_veh_per_h
        FROM evaluation_episodes
    )
    ON ttc_mean, jerk_mean, time_headway_mean, near_miss_2s, near_miss_05s, collisions, emergency_braking,
       travel_time_mean, stops_mean, throughput_veh_per_h
    INTO NAME metric VALUE value
), g AS (
    SELECT experiment, method, mpr, volume, variant, fault, is_cav, metric,
           count(value) AS n, avg(value) AS mean, stddev_samp(value) AS sd
    FROM long
    GROUP BY ALL
)
-- Every metric here is non-negative: a lower bound below 0 is clipped to 0, as in the report.
SELECT g.*,
       greatest(g.mean - t.t * g.sd / sqrt(g.n), 0) AS lo,
       g.mean + t.t * g.sd / sqrt(g.n) AS hi
FROM g ASOF LEFT JOIN student_t_975 t ON g.n - 1 >= t.df;

-- The same bounds side by side, one row per summary row: <metric>_lo, <metric>_hi and the number
-- of seeds, for the canned queries to join on the summary's keys.
CREATE OR REPLACE VIEW evaluation_bounds AS
SELECT *
FROM (PIVOT (SELECT experiment, method, mpr, volume, variant, fault, is_cav, metric, lo, hi FROM evaluation_intervals)
      ON metric IN ('ttc_mean', 'jerk_mean', 'time_headway_mean', 'near_miss_2s', 'near_miss_05s', 'collisions',
                    'emergency_braking', 'travel_time_mean', 'stops_mean', 'throughput_veh_per_h')
      USING max(lo) AS lo, max(hi) AS hi
      GROUP BY experiment, method, mpr, volume, variant, fault, is_cav)
JOIN (SELECT experiment, method, mpr, volume, variant, fault, is_cav, max(n) AS seeds
      FROM evaluation_intervals GROUP BY ALL)
USING (experiment, method, mpr, volume, variant, fault, is_cav);

-- From every evaluation summary row back to what made it: the experiment run's profile and code
-- version, the controller and model version, the model's checkpoint sha256, profile and code
-- version, its dataset, its Optuna study and trial, and the drops' files with their sha256 as the
-- model's card recorded them (lake_sha256: the same file's hash in the lake now; drop_file_unchanged
-- says whether they agree). One row per summary row and drop file; a method without a model
-- (idm, glosa, mpc) has one row with the model columns null.
CREATE OR REPLACE VIEW lineage AS
WITH rows_models AS (
    SELECT s.experiment, s.method, s.mpr, s.volume, s.variant, s.fault, s.is_cav,
           m.controller, m.model_version
    FROM evaluation_summaries s
    LEFT JOIN evaluation_models m
        ON m.experiment = s.experiment AND m.method = s.method AND (m.variant = s.variant OR m.variant IS NULL)
    -- a variant's own row (E3/E4) before the method's row that holds for every variant
    QUALIFY row_number() OVER (PARTITION BY s.experiment, s.method, s.mpr, s.volume, s.variant, s.fault, s.is_cav
                               ORDER BY m.variant IS NULL) = 1
), ds AS (
    SELECT dataset_id, string_agg(source, ', ' ORDER BY source) AS dataset_source,
           any_value(profile) AS dataset_profile
    FROM datasets GROUP BY dataset_id
)
SELECT r.experiment, r.method, r.mpr, r.volume, r.variant, r.fault, r.is_cav,
       run.profile AS eval_profile, run.code_version AS eval_code_version, run.created_utc AS eval_created_utc,
       r.controller, r.model_version,
       mv.algorithm, mv.sha256 AS model_sha256, mv.profile AS model_profile,
       mv.code_version AS model_code_version, mv.created_utc AS model_created_utc,
       mv.dataset_id, ds.dataset_source, ds.dataset_profile, mv.mdp_config_hash,
       mv.optuna_study, mv.optuna_trial, tt.state AS optuna_trial_state, tt.value AS optuna_trial_value,
       coalesce(tt.params, mv.optuna_params) AS optuna_params,
       md.drop_id, md.file AS drop_file, md.sha256 AS drop_sha256, df.sha256 AS lake_sha256,
       (df.sha256 = md.sha256) AS drop_file_unchanged
FROM rows_models r
LEFT JOIN evaluation_runs run ON run.experiment = r.experiment
LEFT JOIN model_versions mv ON mv.version = r.model_version
LEFT JOIN ds ON ds.dataset_id = mv.dataset_id
LEFT JOIN tuning_trials tt ON tt.study = mv.optuna_study AND tt.trial = mv.optuna_trial
LEFT JOIN model_drops md ON md.version = mv.version
LEFT JOIN drop_files df ON df.drop_id = md.drop_id AND df.file = md.file;
