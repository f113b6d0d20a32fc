-- Drops: one row per ingested drop (lake/drop_manifest), and the sha256 of each of its files.

CREATE OR REPLACE TABLE drops (
    drop_id VARCHAR PRIMARY KEY,
    site VARCHAR,
    fps DOUBLE,
    study_approach JSON,
    study_approach_is_default BOOLEAN,
    duration_s DOUBLE,
    trajectory_rows BIGINT,
    vehicles BIGINT,
    manifest_path VARCHAR
);

-- file: the drop's file name with '.' as '_' (trajectories_csv, signal_timing_csv, drop_json),
-- the spelling the dataset manifests and model cards use too. sha256: the file as the lake ingested
-- it; landing_sha256: the landing file's sha256 when the warehouse was loaded (NULL: it is gone).
-- They differ only if the drop changed under its id: `ilsg run` then refuses it and reloads the
-- warehouse, and `ilsg replace-drop` makes them agree again.
CREATE OR REPLACE TABLE drop_files (
    drop_id VARCHAR NOT NULL,
    file VARCHAR NOT NULL,
    sha256 VARCHAR NOT NULL,
    landing_sha256 VARCHAR,
    PRIMARY KEY (drop_id, file)
);
