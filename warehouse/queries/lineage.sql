-- lineage: for every evaluation summary row (controlled vehicles), the model version and checkpoint
-- sha256 behind it, the dataset, the Optuna study and trial, the profiles and code versions, and
-- each drop file's sha256 (and whether the lake's copy still has that hash).
SELECT experiment, method, mpr, volume, variant, fault,
       eval_profile, eval_code_version, controller, model_version, model_sha256, model_profile,
       model_code_version, dataset_id, dataset_source, mdp_config_hash, optuna_study, optuna_trial,
       optuna_trial_state, optuna_trial_value, drop_id, drop_file, drop_sha256, drop_file_unchanged
FROM lineage
WHERE is_cav
ORDER BY experiment, method, mpr, volume, variant, fault, drop_id, drop_file;
