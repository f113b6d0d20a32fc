-- The model registry (registry/cards/*.json, aliases.json, promotions.json).

CREATE OR REPLACE TABLE model_versions (
    version VARCHAR PRIMARY KEY,         -- crr-v3
    algorithm VARCHAR NOT NULL,
    format_version INTEGER,
    created_utc TIMESTAMP,
    sha256 VARCHAR NOT NULL,             -- of the checkpoint's bytes
    checkpoint VARCHAR,
    dataset_id VARCHAR,
    mdp_config_hash VARCHAR,
    profile VARCHAR,
    code_version VARCHAR,
    training_code VARCHAR,               -- sha256 of the code that trained it (pipelines/code_versions.py); null before 2026-12-20
    precision VARCHAR,                   -- bf16 or fp32
    steps BIGINT,
    seeds JSON,
    hyperparameters JSON,
    state_features JSON,
    normalisation JSON,
    reward JSON,
    optuna_study VARCHAR,                -- null when not tuned
    optuna_trial INTEGER,
    optuna_value DOUBLE,
    optuna_params JSON,
    evaluation JSON,
    card_path VARCHAR
);

-- The drops (and their files' sha256) the version's dataset was built from, as its card records them.
CREATE OR REPLACE TABLE model_drops (
    version VARCHAR NOT NULL,
    drop_id VARCHAR NOT NULL,
    file VARCHAR NOT NULL,
    sha256 VARCHAR NOT NULL
);

CREATE OR REPLACE TABLE aliases (
    alias VARCHAR PRIMARY KEY,           -- champion, challenger
    version VARCHAR NOT NULL
);

-- Every successful promotion, in order (seq), with the metrics of the evaluation that decided it.
CREATE OR REPLACE TABLE promotions (
    seq INTEGER PRIMARY KEY,
    alias VARCHAR NOT NULL,
    version VARCHAR NOT NULL,
    previous VARCHAR,
    utc TIMESTAMP,
    reason VARCHAR,
    candidate JSON,
    incumbent JSON
);

-- The training curve in long form: one row per logged step and loss (actor_loss, critic_loss, ...).
CREATE OR REPLACE TABLE training_curves (
    version VARCHAR NOT NULL,
    point INTEGER NOT NULL,              -- order in the card
    step BIGINT,
    metric VARCHAR NOT NULL,
    value DOUBLE
);

-- SUMO evaluations during training (the paper's Fig. 5): per epoch and ensemble member.
CREATE OR REPLACE TABLE evaluation_curves (
    version VARCHAR NOT NULL,
    point INTEGER NOT NULL,
    epoch INTEGER,
    step BIGINT,
    member INTEGER,
    seed INTEGER,
    return DOUBLE,
    ttc_mean DOUBLE,
    jerk_mean DOUBLE
);
