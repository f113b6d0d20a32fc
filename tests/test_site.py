"""The site: its SUMO network builds from the XML sources, runs, and agrees with the site file."""

from __future__ import annotations

import multiprocessing
import shutil
import xml.etree.ElementTree as ET
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import pipelines.sites as sites
from pipelines.atomic import atomic_dir
from pipelines.paths import DataRoot
from pipelines.sites.network import build_network, load_libsumo, network_key, sumo_binary


def _start(net, *extra):
    libsumo = load_libsumo()
    libsumo.start([sumo_binary("sumo"), "--net-file", str(net), "--step-length", "0.5",
                   "--no-step-log", "true", "--no-warnings", "true", *extra])
    return libsumo


def test_network_is_cached_and_rebuilt_when_a_source_changes(site, session_root, tmp_path, monkeypatch):
    net = build_network(site, session_root)
    mtime = net.stat().st_mtime_ns
    assert build_network(site, session_root) == net and net.stat().st_mtime_ns == mtime
    # Edit a copy of the sources: the key changes and a new network is built.
    shutil.copytree(sites.NETWORK_SOURCES, tmp_path / "sumo")
    monkeypatch.setattr(sites, "NETWORK_SOURCES", tmp_path / "sumo")
    assert network_key(site) == net.parent.name
    edg = tmp_path / "sumo" / site.name / "site.edg.xml"
    edg.write_text(edg.read_text().replace('speed="14.0"', 'speed="13.9"', 1))
    assert network_key(site) != net.parent.name
    rebuilt = build_network(site, session_root)
    assert rebuilt != net and rebuilt.exists()


def test_a_cache_folder_built_twice_at_once_keeps_the_first_copy_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "cache" / "key"
    with atomic_dir(target, first_wins=True) as slow:
        (slow / "net.xml").write_text("slow")
        with atomic_dir(target, first_wins=True) as fast:  # another process, done first
            (fast / "net.xml").write_text("fast")
    assert (target / "net.xml").read_text() == "fast"
    assert [p.name for p in target.parent.iterdir()] == ["key"]
    with atomic_dir(target) as replacing:  # an ordinary output replaces what was there
        (replacing / "net.xml").write_text("new")
    assert (target / "net.xml").read_text() == "new"


def _build_in_a_process(site_name: str, home: str) -> str:
    return str(build_network(sites.get_site(site_name), DataRoot(Path(home))))


def test_two_processes_building_the_network_at_once_both_get_it(site, tmp_path):
    # The end state with real netconvert runs; the interleaving that failed (the other copy published
    # first) is rare here and is the test above's, made certain.
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        nets = list(pool.map(_build_in_a_process, [site.name] * 2, [str(tmp_path)] * 2))
    assert nets[0] == nets[1] and Path(nets[0]).stat().st_size > 0
    assert [p.name for p in Path(nets[0]).parent.parent.iterdir()] == [Path(nets[0]).parent.name]


def test_network_matches_the_site_file(site, net):
    root = ET.parse(net).getroot()
    edges = {e.get("id"): e for e in root.iter("edge") if not e.get("id").startswith(":")}
    approaches = [e for e in edges if e.endswith("2C")]
    assert sorted(approaches) == ["E2C", "N2C", "S2C", "W2C"]  # four legs
    study = edges[site.study_edge]
    lanes = list(study.iter("lane"))
    assert len(lanes) == 5
    for lane in lanes:
        assert float(lane.get("speed")) == pytest.approx(site.speed_limit_mps)
        assert float(lane.get("length")) >= 300.0
        end = lane.get("shape").split()[-1].split(",")
        # The lane ends on the site's stop line.
        (x1, y1), (x2, y2) = site.study_stop_line_m
        assert float(end[1]) == pytest.approx(y1, abs=0.05)
        assert min(x1, x2) <= float(end[0]) <= max(x1, x2)
    # Every study laneId is a through lane of the study edge; every SUMO lane has a laneId.
    by_id = {lane.citysim_lane_id: lane for lane in site.lanes}
    for lane_id in site.study_lane_ids:
        assert by_id[lane_id].sumo_lane.startswith(site.study_edge + "_")
        assert by_id[lane_id].movement == "through"
    net_lanes = {lane.get("id") for e in edges.values() for lane in e.iter("lane")}
    assert net_lanes == {lane.sumo_lane for lane in site.lanes}
    # The stop line is in the drone's field of view, with most of the approach before it.
    (x1, y1), _ = site.study_stop_line_m
    assert site.frame.contains(x1 + 1.0, y1 + 150.0) and site.frame.contains(x1 + 1.0, y1)


def test_signal_program_has_the_31_4_55_split_and_groups_are_consistent(site, net):
    traci = _start(net)
    try:
        states = []
        for _ in range(int(3 * site.cycle_s / 0.5)):
            traci.simulationStep()
            states.append(traci.trafficlight.getRedYellowGreenState(site.tls_id))
        controlled = traci.trafficlight.getControlledLinks(site.tls_id)
    finally:
        traci.close()
    # Each link of a group shows the same state at every step.
    for group in site.signal_groups:
        for s in states:
            assert len({s[i] for i in group.link_indices}) == 1, group.name
    # Every group's G/Y/R split in the running program is the site file's nominal one.
    for group in site.signal_groups:
        i = group.link_indices[0]
        seq = "".join({"G": "G", "g": "G", "y": "Y", "r": "R"}[s[i]] for s in states)
        one = seq[int(site.cycle_s / 0.5): int(2 * site.cycle_s / 0.5)]
        assert {k: one.count(k) * 0.5 for k in "GYR"} == site.nominal_durations_s[group.name], group.name
    sbt = site.group(site.study_signal_group).link_indices[0]
    assert controlled[sbt][0][0].startswith(site.study_edge + "_")
    seq = "".join({"G": "G", "g": "G", "y": "Y", "r": "R"}[s[sbt]] for s in states)
    cycle = seq[int(site.cycle_s / 0.5): int(2 * site.cycle_s / 0.5)]
    assert (cycle.count("G") * 0.5, cycle.count("Y") * 0.5, cycle.count("R") * 0.5) == (31.0, 4.0, 55.0)


def test_signal_phases_are_conflict_free(site, net):
    root = ET.parse(net).getroot()
    junction = next(j for j in root.iter("junction") if j.get("id") == site.tls_id)
    foes = {int(r.get("index")): r.get("foes")[::-1] for r in junction.iter("request")}  # char j: link j
    logic = next(t for t in root.iter("tlLogic") if t.get("id") == site.tls_id)
    phases = [p.get("state") for p in logic.iter("phase")]
    assert sum(float(p.get("duration")) for p in logic.iter("phase")) == site.cycle_s
    for state in phases:
        green = [i for i, c in enumerate(state) if c in "Gg"]
        for i in green:
            for j in green:
                assert foes[i][j] == "0", f"links {i} and {j} conflict in phase {state}"
    # Every link is green in some phase: no movement is starved.
    assert all(any(p[i] in "Gg" for p in phases) for i in range(len(phases[0])))


def test_sumo_runs_traffic_through_the_network(site, net, tmp_path):
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        '<routes><route id="sb" edges="N2C C2S"/>'
        '<flow id="f" route="sb" begin="0" end="60" period="4" departLane="2" departSpeed="max"/></routes>')
    traci = _start(net, "--route-files", str(routes))
    try:
        arrived = 0
        for _ in range(int(300 / 0.5)):
            traci.simulationStep()
            arrived += traci.simulation.getArrivedNumber()
        collisions = traci.simulation.getCollidingVehiclesNumber()
    finally:
        traci.close()
    assert arrived == 15 and collisions == 0


def test_frame_conversions_round_trip(site):
    fr = site.frame
    x, y = np.array([-20.0, 35.5]), np.array([100.0, -42.0])
    xf, yf = fr.sumo_to_ft(x, y)
    bx, by = fr.ft_to_sumo(xf, yf)
    np.testing.assert_allclose(bx, x)
    np.testing.assert_allclose(by, y)
    # Heading is from north clockwise; course is atan2(dy, dx) in the y-down image frame.
    np.testing.assert_allclose(fr.heading_to_course([180.0, 90.0, 0.0, 270.0]), [90.0, 0.0, -90.0, 180.0 - 360.0])
    assert site.study_direction_frame == [0.0, 1.0]
    lat, lon = fr.sumo_to_latlon(0.0, 0.0)
    assert (float(lat), float(lon)) == fr.geo_ref
