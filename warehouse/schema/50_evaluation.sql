-- Experiments E1-E6 (lake/experiments/<experiment>/: run.json and the evaluation parquet).
-- Only experiments whose run.json exists are loaded: it is written last, after every table.

CREATE OR REPLACE TABLE evaluation_runs (
    experiment VARCHAR PRIMARY KEY,      -- e1_methods, e2_mixed_traffic, ...
    profile VARCHAR,
    code_version VARCHAR,
    code_fingerprint VARCHAR,            -- sha256 of the code and SQL that computed it (null before 2026-12-19)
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

-- summary.parquet: per (method, mpr, volume, variant, fault, is_cav), over the control zone;
-- pipelines/metrics.py defines each metric.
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
    ttc_cap_share DOUBLE,                -- share of the TTC-defined steps above the 30 s cap
    jerk_mean DOUBLE, jerk_std DOUBLE, jerk_cv DOUBLE,
    time_headway_mean DOUBLE, time_headway_std DOUBLE, time_headway_cv DOUBLE,
    time_headway_cap_share DOUBLE,       -- share of the headway steps above the 10 s cap
    near_miss_2s DOUBLE,                 -- over the steps where TTC is defined (the paper's Table 4)
    near_miss_2s_all_steps DOUBLE,       -- over all steps
    near_miss_05s DOUBLE,
    near_miss_05s_all_steps DOUBLE,
    emergency_braking BIGINT,            -- vehicle-steps braking at 4.5 m/s² or harder
    emergency_braking_share DOUBLE,      -- their share of the vehicle-steps
    ood_share DOUBLE,                    -- decisions with a feature outside the policy's training support
    shield_share DOUBLE,                 -- decisions the safety law cut by more than 0.5 m/s² (leader or signal)
    entered BIGINT,                      -- vehicles entering the control zone after the warm-up
    eligible BIGINT,                     -- of those, early enough to cross it and wait out one cycle
    reached BIGINT,                      -- vehicles reaching the stop line
    reached_line_share DOUBLE,           -- eligible vehicles that reached the stop line
    stopped_share DOUBLE,                -- eligible vehicles that stood still for more than one cycle
    travel_time_mean DOUBLE,             -- zone travel time of every entered vehicle (censored at the end)
    travel_time_censored_share DOUBLE,   -- entered vehicles still in the zone when the episode ended
    stops_mean DOUBLE,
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
    ttc_cap_share DOUBLE,                -- share of the TTC-defined steps above the 30 s cap
    jerk_mean DOUBLE, jerk_std DOUBLE, jerk_cv DOUBLE,
    time_headway_mean DOUBLE, time_headway_std DOUBLE, time_headway_cv DOUBLE,
    time_headway_cap_share DOUBLE,       -- share of the headway steps above the 10 s cap
    near_miss_2s DOUBLE,                 -- over the steps where TTC is defined (the paper's Table 4)
    near_miss_2s_all_steps DOUBLE,       -- over all steps
    near_miss_05s DOUBLE,
    near_miss_05s_all_steps DOUBLE,
    emergency_braking BIGINT,            -- vehicle-steps braking at 4.5 m/s² or harder
    emergency_braking_share DOUBLE,      -- their share of the vehicle-steps
    ood_share DOUBLE,                    -- decisions with a feature outside the policy's training support
    shield_share DOUBLE,                 -- decisions the safety law cut by more than 0.5 m/s² (leader or signal)
    entered BIGINT,                      -- vehicles entering the control zone after the warm-up
    eligible BIGINT,                     -- of those, early enough to cross it and wait out one cycle
    reached BIGINT,                      -- vehicles reaching the stop line
    reached_line_share DOUBLE,           -- eligible vehicles that reached the stop line
    stopped_share DOUBLE,                -- eligible vehicles that stood still for more than one cycle
    travel_time_mean DOUBLE,             -- zone travel time of every entered vehicle (censored at the end)
    travel_time_censored_share DOUBLE,   -- entered vehicles still in the zone when the episode ended
    stops_mean DOUBLE,
    throughput_veh_per_h DOUBLE,
    collisions BIGINT,
    decisions_per_s DOUBLE,
    ms_per_decision DOUBLE
);

-- decisions.parquet: per episode, the controller that ran, its decision count and time, and the
-- episode's window and control zone (what the driving metrics are measured over).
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
    evaluated_s DOUBLE,
    warmup_s DOUBLE,
    duration_s DOUBLE,
    step_s DOUBLE,
    zone_start_m DOUBLE,                 -- the control zone's start, m before the stop line
    approach_length_m DOUBLE,            -- the study approach's length (vehicles depart at its start)
    free_speed_mps DOUBLE,
    cycle_s DOUBLE
);

-- vehicles.parquet: per episode, every vehicle the demand sent onto the study approach — when it was
-- scheduled to depart, first on the approach, in the control zone, and its last step before the stop
-- line (null where that never happened): what reached_line_share and the zone travel time are made of.
CREATE OR REPLACE TABLE evaluation_vehicles (
    experiment VARCHAR NOT NULL,
    eval_id VARCHAR NOT NULL,
    method VARCHAR NOT NULL,
    mpr DOUBLE,
    volume VARCHAR,
    seed INTEGER,
    variant VARCHAR,
    fault VARCHAR,
    veh_id VARCHAR NOT NULL,
    is_cav BOOLEAN,
    depart_s DOUBLE,
    inserted_s DOUBLE,
    zone_s DOUBLE,
    line_s DOUBLE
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
