-- tuning_summary: each Optuna study — trials by state, the best trial, its value and
-- hyperparameters, and the model versions trained from it.
WITH best AS (
    SELECT study, journal, trial AS best_trial, value AS best_value, params AS best_params
    FROM tuning_trials
    WHERE state = 'COMPLETE' AND value IS NOT NULL
    QUALIFY row_number() OVER (PARTITION BY journal, study
                               ORDER BY CASE WHEN direction = 'MINIMIZE' THEN value ELSE -value END, trial) = 1
), counts AS (
    SELECT study, journal, any_value(direction) AS direction, count(*) AS trials,
           count(*) FILTER (state = 'COMPLETE') AS complete, count(*) FILTER (state = 'PRUNED') AS pruned,
           count(*) FILTER (state = 'FAIL') AS failed, min(datetime_start) AS started, max(datetime_complete) AS finished
    FROM tuning_trials GROUP BY study, journal
), trained AS (
    SELECT optuna_study AS study, string_agg(version, ', ' ORDER BY version) AS model_versions
    FROM model_versions WHERE optuna_study IS NOT NULL GROUP BY optuna_study
)
SELECT c.study, c.direction, c.trials, c.complete, c.pruned, c.failed, b.best_trial, b.best_value,
       b.best_params, t.model_versions, c.started, c.finished, c.journal
FROM counts c
LEFT JOIN best b USING (study, journal)
LEFT JOIN trained t USING (study)
ORDER BY c.study;
