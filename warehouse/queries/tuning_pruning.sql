-- tuning_pruning: how each Optuna study's pruner spent its budget — per rung (the epochs after
-- which trials were evaluated), the finished trials evaluated there, their share of the study's
-- finished trials and of the rung before, and the epochs a finished trial trained on average
-- (models.tuning.rung_survival; a third going on per rung would be successive halving's textbook).
WITH finished AS (
    SELECT study, journal, trial FROM tuning_trials WHERE state IN ('COMPLETE', 'PRUNED')
), reached AS (
    SELECT v.study, v.journal, v.step AS epoch, count(*) AS trials
    FROM tuning_intermediate_values v JOIN finished f USING (study, journal, trial)
    GROUP BY v.study, v.journal, v.step
), totals AS (
    SELECT f.study, f.journal, count(*) AS finished, avg(last_epoch) AS epochs_per_trial
    FROM finished f
    LEFT JOIN (SELECT study, journal, trial, max(step) AS last_epoch FROM tuning_intermediate_values
               GROUP BY study, journal, trial) l USING (study, journal, trial)
    GROUP BY f.study, f.journal
)
SELECT r.study, r.epoch, r.trials, t.finished,
       r.trials / t.finished AS share,
       r.trials / lag(r.trials) OVER (PARTITION BY r.journal, r.study ORDER BY r.epoch) AS of_previous,
       t.epochs_per_trial, r.journal
FROM reached r JOIN totals t USING (study, journal)
ORDER BY r.study, r.journal, r.epoch;
