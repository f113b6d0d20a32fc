-- MDP datasets: the main one (lake/mdp_dataset) and the variants E3/E4 retrain on
-- (lake/mdp_dataset_variants/<variant>), from their manifest.json.

CREATE OR REPLACE TABLE datasets (
    source VARCHAR PRIMARY KEY,          -- the lake table: mdp_dataset or mdp_dataset_variants/<variant>
    variant VARCHAR,                     -- null for the main dataset
    dataset_id VARCHAR NOT NULL,
    profile VARCHAR,
    mdp_config_hash VARCHAR,
    mdp_config JSON,
    state_features JSON,
    transitions BIGINT,
    episodes_train BIGINT,
    episodes_validation BIGINT,
    manifest_path VARCHAR
);

-- The drops a dataset was built from, with the files' sha256 at build time.
CREATE OR REPLACE TABLE dataset_drops (
    source VARCHAR NOT NULL,
    dataset_id VARCHAR NOT NULL,
    drop_id VARCHAR NOT NULL,
    file VARCHAR NOT NULL,
    sha256 VARCHAR NOT NULL
);
