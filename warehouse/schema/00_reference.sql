-- Reference tables the views and queries share, and the record of the last load.
-- Every table here is replaced whole by each load (warehouse/load.py), inside one transaction.

-- Two-sided 95 % quantiles of Student's t (scipy.stats.t.ppf(0.975, df)), for t-intervals over
-- seeds. A df between two rows takes the smaller df's quantile (the wider, conservative interval).
CREATE OR REPLACE TABLE student_t_975 (df INTEGER PRIMARY KEY, t DOUBLE NOT NULL);
INSERT INTO student_t_975 VALUES
    (1, 12.7062), (2, 4.3027), (3, 3.1824), (4, 2.7764), (5, 2.5706), (6, 2.4469), (7, 2.3646),
    (8, 2.3060), (9, 2.2622), (10, 2.2281), (11, 2.2010), (12, 2.1788), (13, 2.1604), (14, 2.1448),
    (15, 2.1314), (16, 2.1199), (17, 2.1098), (18, 2.1009), (19, 2.0930), (20, 2.0860), (21, 2.0796),
    (22, 2.0739), (23, 2.0687), (24, 2.0639), (25, 2.0595), (26, 2.0555), (27, 2.0518), (28, 2.0484),
    (29, 2.0452), (30, 2.0423), (40, 2.0211), (50, 2.0086), (60, 2.0003), (80, 1.9901), (100, 1.9840),
    (120, 1.9799), (200, 1.9719), (500, 1.9647), (1000, 1.9623);

-- The load that wrote this file: when, by which profile and code, from which data root.
CREATE OR REPLACE TABLE warehouse_load (
    loaded_utc TIMESTAMP NOT NULL,
    profile VARCHAR NOT NULL,
    code_version VARCHAR NOT NULL,
    home VARCHAR NOT NULL
);
