-- Reference tables the views and queries share, and the record of the last load.
-- Every table here is replaced whole by each load (warehouse/load.py), inside one transaction.

-- Two-sided 95 % quantiles of Student's t for t-intervals over seeds, df = 1 … 1000, filled by
-- the load from `pipelines.stats.t_quantile_975` (the report uses the same function).
CREATE OR REPLACE TABLE student_t_975 (df INTEGER PRIMARY KEY, t DOUBLE NOT NULL);

-- The load that wrote this file: when, by which profile and code, from which data root.
CREATE OR REPLACE TABLE warehouse_load (
    loaded_utc TIMESTAMP NOT NULL,
    profile VARCHAR NOT NULL,
    code_version VARCHAR NOT NULL,
    home VARCHAR NOT NULL
);
