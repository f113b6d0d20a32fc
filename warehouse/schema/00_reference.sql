-- Reference tables the views and queries share, and the record of the last load.
-- Every table here is replaced whole by each load (warehouse/load.py), inside one transaction.

-- Two-sided 95 % quantiles of Student's t for t-intervals over seeds, df = 1 … 1000, filled by
-- the load from `pipelines.stats.t_quantile_975` (the report uses the same function).
CREATE OR REPLACE TABLE student_t_975 (df INTEGER PRIMARY KEY, t DOUBLE NOT NULL);

-- The range of each per-episode metric's values, which its interval over seeds is clipped to:
-- every metric at 0 below, the shares (`pipelines.metrics.SHARES`) at 1 above, filled by the load
-- from that one definition (the report clips the same way).
CREATE OR REPLACE TABLE metric_range (metric VARCHAR PRIMARY KEY, lower DOUBLE NOT NULL, upper DOUBLE);

-- Whether a row's vehicles drive against a reference row on the same demand: reached share at least
-- reached_min and at most reached_margin below the reference's, zone travel time at most
-- travel_time_ratio times the reference's; and the most of its decisions the safety law may cut for
-- a policy still to count as driving on its own (shield_max). One row, filled by the load from
-- `pipelines.driving_criteria` (what the promotion gate, `ilsg drive-check` and the report's marks use).
CREATE OR REPLACE TABLE drive_criteria (
    reached_min DOUBLE NOT NULL,
    reached_margin DOUBLE NOT NULL,
    travel_time_ratio DOUBLE NOT NULL,
    shield_max DOUBLE NOT NULL
);

-- Those criteria as one function for the queries (`acceptance.drives` in SQL): false where a share
-- or a travel time is missing, as `ilsg drive-check` fails it.
CREATE OR REPLACE MACRO drives_against(reached, travel_time, ref_reached, ref_travel_time) AS (
    SELECT coalesce(reached >= d.reached_min AND reached >= ref_reached - d.reached_margin - 1e-12
                    AND travel_time <= d.travel_time_ratio * ref_travel_time + 1e-9, false)
    FROM drive_criteria d
);

-- Whether the safety law drove a row: it cut more than shield_max of the decisions (its TTC and
-- headway are then partly the law's); NULL where the share is missing.
CREATE OR REPLACE MACRO law_drove(shield_share) AS (
    SELECT shield_share > d.shield_max + 1e-12 FROM drive_criteria d
);

-- The load that wrote this file: when, by which profile and code, from which data root.
CREATE OR REPLACE TABLE warehouse_load (
    loaded_utc TIMESTAMP NOT NULL,
    profile VARCHAR NOT NULL,
    code_version VARCHAR NOT NULL,
    home VARCHAR NOT NULL
);
