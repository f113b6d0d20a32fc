-- Experiments E1-E6 (lake/experiments/<experiment>/: run.json and the evaluation parquet).
-- Only experiments whose run.json exists are loaded: it is written last, after every table.

CREATE OR REPLACE TABLE evaluation_runs (
    experiment VARCHAR PRIMARY KEY,      -- e1_methods, e2_mixed_traffic, ...
    profile VARCHAR,
    code_version VARCHAR,
    created_utc TIMESTAMP,
    seeds INTEGER,
    scenario JSON,
    run JSON,                            -- the whole run.json
    path VARCHAR,
    tables JSON                          -- the parquet files loaded
);

-- Which controller and model version each method (and, in E3/E4, each variant) ran.
-- variant null: the row holds for every variant of the method.
CREATE OR REPLACE TABLE evaluation_models (
    experiment VARCHAR NOT NULL,
    method VARCHAR NOT NULL,
    variant VARCHAR,
    controller VARCHAR,
    model_version VARCHAR,
    mdp_variant VARCHAR,
    w1 DOUBLE,
    w2 DOUBLE,
    w3 DOUBLE
);

-- E5's faults by name, with their FaultConfig fields.
CREATE OR REPLACE TABLE evaluation_faults (
    experiment VARCHAR NOT NULL,
    fault VARCHAR NOT NULL,
    config JSON
);

-- summary.parquet: per (method, mpr, volume, variant, fault, is_cav); pipelines/metrics.py defines each metric.
CREATE OR REPLACE TABLE evaluation_summaries (
    experiment VARCHAR NOT NULL,
    method VARCHAR NOT NULL,
    mpr DOUBLE,
    volume VARCHAR,
    variant VARCHAR,
    fault VARCHAR,
    is_cav BOOLEAN,
    vehicle_steps BIGINT,
    vehicles BIGINT,
    ttc_mean DOUBLE, ttc_std DOUBLE, ttc_cv DOUBLE,
    jerk_mean DOUBLE, jerk_std DOUBLE, jerk_cv DOUBLE,
    time_headway_mean DOUBLE, time_headway_std DOUBLE, time_headway_cv DOUBLE,
    near_miss_2s DOUBLE,
    near_miss_05s DOUBLE,
    emergency_braking BIGINT,
    travel_time_mean DOUBLE,
    stops_mean DOUBLE,
    reached BIGINT,
    throughput_veh_per_h DOUBLE,
    collisions BIGINT,
    decisions_per_s DOUBLE,
    ms_per_decision DOUBLE
);

-- episodes.parquet: the same metrics per episode (eval_id, one seed) and vehicle class.
CREATE OR REPLACE TABLE evaluation_episodes (
    experiment VARCHAR NOT NULL,
    eval_id VARCHAR NOT NULL,
    method VARCHAR NOT NULL,
    mpr DOUBLE,
    volume VARCHAR,
    seed INTEGER,
    variant VARCHAR,
    fault VARCHAR,
    is_cav BOOLEAN,
    vehicle_steps BIGINT,
    vehicles BIGINT,
    ttc_mean DOUBLE, ttc_std DOUBLE, ttc_cv DOUBLE,
    jerk_mean DOUBLE, jerk_std DOUBLE, jerk_cv DOUBLE,
    time_headway_mean DOUBLE, time_headway_std DOUBLE, time_headway_cv DOUBLE,
    near_miss_2s DOUBLE,
    near_miss_05s DOUBLE,
    emergency_braking BIGINT,
    travel_time_mean DOUBLE,
    stops_mean DOUBLE,
    reached BIGINT,
    throughput_veh_per_h DOUBLE,
    collisions BIGINT,
    decisions_per_s DOUBLE,
    ms_per_decision DOUBLE
);

-- decisions.parquet: per episode, the controller that ran and its decision count and time.
CREATE OR REPLACE TABLE evaluation_decisions (
    experiment VARCHAR NOT NULL,
    eval_id VARCHAR NOT NULL,
    method VARCHAR NOT NULL,
    mpr DOUBLE,
    volume VARCHAR,
    seed INTEGER,
    variant VARCHAR,
    fault VARCHAR,
    controller VARCHAR,
    decisions BIGINT,
    decision_time_s DOUBLE,
    wall_s DOUBLE,
    sim_s DOUBLE,
    evaluated_s DOUBLE
);

-- collisions.parquet: SUMO's collision events.
CREATE OR REPLACE TABLE evaluation_collisions (
    experiment VARCHAR NOT NULL,
    eval_id VARCHAR NOT NULL,
    method VARCHAR NOT NULL,
    mpr DOUBLE,
    volume VARCHAR,
    seed INTEGER,
    variant VARCHAR,
    fault VARCHAR,
    t_s DOUBLE,
    collider VARCHAR,
    victim VARCHAR,
    type VARCHAR,
    lane VARCHAR
);

-- E6's decision_times.parquet: the wall time of each sampled decision.
CREATE OR REPLACE TABLE decision_times (
    experiment VARCHAR NOT NULL,
    method VARCHAR NOT NULL,
    decision BIGINT NOT NULL,
    time_ms DOUBLE
);
