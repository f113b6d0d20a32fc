-- Optuna studies ($ILSG_HOME/optuna/*.journal), read through Optuna's own storage API.

CREATE OR REPLACE TABLE tuning_trials (
    study VARCHAR NOT NULL,
    trial INTEGER NOT NULL,              -- the trial's number in its study
    journal VARCHAR NOT NULL,
    direction VARCHAR,
    state VARCHAR NOT NULL,              -- COMPLETE, PRUNED, FAIL, RUNNING, WAITING
    value DOUBLE,                        -- null unless COMPLETE (single objective)
    objective_values JSON,               -- every objective's value (multi-objective studies)
    params JSON,
    intermediate_values JSON,            -- {"step": value}
    user_attrs JSON,
    datetime_start TIMESTAMP,
    datetime_complete TIMESTAMP,
    duration_s DOUBLE,
    PRIMARY KEY (journal, study, trial)
);

CREATE OR REPLACE TABLE tuning_intermediate_values (
    study VARCHAR NOT NULL,
    trial INTEGER NOT NULL,
    journal VARCHAR NOT NULL,
    step BIGINT NOT NULL,
    value DOUBLE
);
