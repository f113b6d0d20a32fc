"""Every definition loads, and nothing happens at import."""

import dagster as dg

from ilsg_assets.definitions import defs


def test_definitions_load_and_hold_the_ingest_graph():
    d = defs()
    keys = {k.to_user_string() for k in d.resolve_all_asset_keys()}
    assert {"raw_trajectories", "raw_signal_timing", "drop_manifest"} <= keys
    assert d.resolve_job_def("drop_job") is not None
    sensor = d.resolve_sensor_def("landing_sensor")
    assert sensor.default_status == dg.DefaultSensorStatus.RUNNING
    checks = {k.name for k in d.resolve_asset_graph().asset_check_keys}
    assert {"raw_trajectories_schema", "raw_signal_timing_schema"} <= checks
    dg.Definitions.validate_loadable(d)


def test_every_asset_carries_the_code_version_of_the_code_its_group_reaches():
    from pipelines.code_versions import module_code_version

    specs = list(defs().resolve_all_asset_specs())
    assert len(specs) >= 19
    for spec in specs:
        assert spec.code_version == module_code_version(f"ilsg_assets.defs.{spec.group_name}.assets"), spec.key
    by_group = {spec.group_name: spec.code_version for spec in specs}
    assert len(set(by_group.values())) == len(by_group), "each group reaches different code"
