-- The lineage view (the intervals are in 90_intervals.sql).

-- From every evaluation summary row back to what made it: the experiment run's profile and code
-- version, the controller and model version, the model's checkpoint sha256, profile and code
-- version, its dataset, its Optuna study and trial, and the drops' files with their sha256 as the
-- model's card recorded them (drop_sha256), the lake's (lake_sha256) and the landing file's when the
-- warehouse was loaded (landing_sha256). drop_file_unchanged: the landing file still is what the lake
-- ingested (false when it changed or is gone); card_matches_lake: the model was trained on the drop
-- the lake holds now (false for a model trained before `ilsg replace-drop`). One row per summary row
-- and drop file; a method without a model (idm, glosa, mpc) has one row with the model columns null.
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
       df.landing_sha256,
       CASE WHEN md.drop_id IS NOT NULL THEN coalesce(df.landing_sha256 = df.sha256, false) END AS drop_file_unchanged,
       (df.sha256 = md.sha256) AS card_matches_lake
FROM rows_models r
LEFT JOIN evaluation_runs run ON run.experiment = r.experiment
LEFT JOIN model_versions mv ON mv.version = r.model_version
LEFT JOIN ds ON ds.dataset_id = mv.dataset_id
LEFT JOIN tuning_trials tt ON tt.study = mv.optuna_study AND tt.trial = mv.optuna_trial
LEFT JOIN model_drops md ON md.version = mv.version
LEFT JOIN drop_files df ON df.drop_id = md.drop_id AND df.file = md.file;
