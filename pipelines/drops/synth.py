"""Synthetic CitySim drops: heterogeneous human drivers simulated in SUMO on the site, written
in exactly the drop contract's format with drone-tracking realism.

The real CitySim data is released on request only; this generator lets the whole chain run
without it. What makes it realistic:

- drivers: SUMO's EIDM car-following model (driver imperfection: estimation errors, reaction
  time, persistence) with per-driver desired speed, time gap, acceleration, deceleration and
  reaction time drawn from one latent "style" (cautious to aggressive) plus individual noise;
  about 5 % heavy vehicles;
- traffic: Poisson arrivals on every approach and movement (right, through, left);
- recording: SUMO at 10 Hz, interpolated to 30 frames per second, only while the vehicle's
  centre is inside the drone's field of view; smooth tracker jitter on positions (a few
  centimetres, so speed stays consistent with the motion); occasional track breaks, where
  the tracker loses a vehicle for a few frames and picks it up under a new carId;
- signal timing read from SUMO's controller, with occasional missing intervals, as real
  signal logs have.

Same seed and same SUMO, byte-identical drop.
"""

from __future__ import annotations

import json
import math
from array import array
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import polars as pl

from pipelines import citysim
from pipelines.atomic import atomic_dir
from pipelines.demand import poisson_arrivals
from pipelines.paths import DataRoot
from pipelines.sites import DEFAULT_SITE, Site, get_site
from pipelines.sites.network import SUMO_STATE_LETTER, build_network, load_libsumo, sumo_binary, sumo_version

GENERATOR_VERSION = 1


@dataclass(frozen=True)
class SynthConfig:
    """Everything a synthetic drop depends on; recorded in its drop.json."""

    #: Minutes of recording (after the warm-up).
    minutes: float = 10.0
    #: Seed of SUMO and of every random draw.
    seed: int = 0
    #: Site module name in `pipelines/sites/`.
    site: str = DEFAULT_SITE
    #: Simulated seconds before recording starts, so that the network is in steady state.
    warmup_s: float = 180.0
    #: SUMO step length (s); 0.1 s records at 10 Hz.
    step_s: float = 0.1
    #: Frames per second of the written drop (CitySim: 30).
    fps: int = 30
    #: Multiplier on the site's hourly demand.
    demand_scale: float = 1.0
    #: Standard deviation of the tracker's position jitter (m).
    position_noise_m: float = 0.06
    #: Rate at which the tracker loses a visible vehicle and re-identifies it under a new carId (1/s).
    track_break_per_s: float = 0.006
    #: Share of signal intervals missing from the signal log.
    signal_gap_share: float = 0.04
    #: Share of heavy vehicles (trucks, buses).
    heavy_share: float = 0.05


@dataclass(frozen=True)
class SynthSummary:
    drop_dir: Path
    trajectories: int
    rows: int
    vehicles_simulated: int
    study_trajectories: int
    signal_intervals: int
    signal_intervals_removed: int


# ------------------------------------------------------------------------------------ population

def draw_drivers(n: int, rng: np.random.Generator, heavy_share: float) -> dict[str, np.ndarray]:
    """Per-driver parameters. A latent style z (cautious < 0 < aggressive) correlates them."""
    z = rng.standard_normal(n)
    heavy = rng.random(n) < heavy_share
    noise = lambda scale: scale * rng.standard_normal(n)  # noqa: E731
    d = {
        "heavy": heavy,
        "speed_factor": np.clip(1.0 + 0.07 * z + noise(0.04), 0.75, 1.3),
        "tau": np.clip(1.3 - 0.3 * z + noise(0.15), 0.6, 2.6),
        "accel": np.clip(2.2 + 0.45 * z + noise(0.25), 1.0, 3.6),
        "decel": np.clip(3.6 + 0.5 * z + noise(0.3), 2.4, 5.0),
        "reaction": np.clip(0.8 - 0.15 * z + noise(0.15), 0.3, 1.6),
        "min_gap": np.clip(2.3 - 0.4 * z + noise(0.3), 1.0, 4.0),
        "length": np.clip(4.7 + 0.45 * rng.standard_normal(n), 3.6, 5.9),
        "width": np.clip(1.85 + 0.08 * rng.standard_normal(n), 1.6, 2.1),
    }
    d["length"] = np.where(heavy, rng.uniform(8.0, 13.0, n), d["length"])
    d["width"] = np.where(heavy, 2.5, d["width"])
    d["accel"] = np.where(heavy, np.minimum(d["accel"], 1.3), d["accel"])
    d["decel"] = np.where(heavy, np.minimum(d["decel"], 3.5), d["decel"])
    d["speed_factor"] = np.where(heavy, np.minimum(d["speed_factor"], 1.0), d["speed_factor"])
    return d


def draw_demand(site: Site, cfg: SynthConfig, rng: np.random.Generator):
    """Poisson departures on every approach over warm-up plus recording: (depart_s, movement index, lane)."""
    rates = {a: site.demand_veh_per_h[a] * cfg.demand_scale for a in site.approach_edges}
    return poisson_arrivals(site, rates, cfg.warmup_s + cfg.minutes * 60.0, rng)


def write_routes(path: Path, site: Site, departs, moves, lanes, drivers) -> None:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    for i, m in enumerate(site.movements):
        lines.append(f'    <route id="r{i}" edges="{m.approach} {m.exit}"/>')
    for i in range(len(departs)):
        heavy = bool(drivers["heavy"][i])
        lines.append(
            f'    <vType id="t{i}" vClass="{"truck" if heavy else "passenger"}" carFollowModel="EIDM"'
            f' length="{drivers["length"][i]:.2f}" width="{drivers["width"][i]:.2f}"'
            f' minGap="{drivers["min_gap"][i]:.2f}" accel="{drivers["accel"][i]:.2f}"'
            f' decel="{drivers["decel"][i]:.2f}" emergencyDecel="9.0" tau="{drivers["tau"][i]:.2f}"'
            f' speedFactor="{drivers["speed_factor"][i]:.3f}" speedDev="0"'
            f' treaction="{drivers["reaction"][i]:.2f}" laneChangeModel="LC2013"/>'
        )
        lines.append(
            f'    <vehicle id="v{i}" type="t{i}" route="r{moves[i]}" depart="{departs[i]:.1f}"'
            f' departLane="{lanes[i]}" departSpeed="max" departPos="base"/>'
        )
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


# ------------------------------------------------------------------------------------- simulation

def _simulate(site: Site, cfg: SynthConfig, net: Path, routes: Path,
              progress: Callable[[int, int], None] | None):
    """Run SUMO and record every vehicle near the field of view at each step."""
    traci = load_libsumo()
    tc = traci.constants

    fr = site.frame
    margin = 15.0  # m: the recorded point is the front bumper; the exact test uses the centre
    x_lo, x_hi = fr.origin_m[0] - margin, fr.origin_m[0] + fr.width_px * fr.ft_per_px * citysim.FT_TO_M + margin
    y_hi, y_lo = fr.origin_m[1] + margin, fr.origin_m[1] - fr.height_px * fr.ft_per_px * citysim.FT_TO_M - margin
    lane_code = site.lane_map

    warm_steps = int(round(cfg.warmup_s / cfg.step_s))
    rec_steps = int(round(cfg.minutes * 60.0 / cfg.step_s))
    # One sample past the end, so that the last frames interpolate towards it like the others.
    total = warm_steps + rec_steps + 1
    cols = {k: array(t) for k, t in (("m", "i"), ("veh", "i"), ("x", "d"), ("y", "d"),
                                      ("angle", "d"), ("speed", "d"), ("lane", "i"))}
    tls_states: list[str] = []
    vars_ = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_LANE_ID]
    traci.start([
        sumo_binary("sumo"), "--net-file", str(net), "--route-files", str(routes),
        "--step-length", str(cfg.step_s), "--seed", str(cfg.seed),
        "--lanechange.duration", "2.0", "--time-to-teleport", "300",
        "--collision.action", "warn", "--no-step-log", "true", "--no-warnings", "true",
        "--duration-log.disable", "true", "--begin", "0",
    ])
    try:
        # Sample m = 0 is the state at sim time warmup_s, i.e. after step warm_steps.
        for k in range(1, total + 1):
            traci.simulationStep()
            for vid in traci.simulation.getDepartedIDList():
                traci.vehicle.subscribe(vid, vars_)
            if k >= warm_steps:
                m = k - warm_steps
                if m < rec_steps:
                    tls_states.append(traci.trafficlight.getRedYellowGreenState(site.tls_id))
                for vid, r in traci.vehicle.getAllSubscriptionResults().items():
                    x, y = r[tc.VAR_POSITION]
                    if x_lo <= x <= x_hi and y_lo <= y <= y_hi:
                        cols["m"].append(m)
                        cols["veh"].append(int(vid[1:]))
                        cols["x"].append(x)
                        cols["y"].append(y)
                        cols["angle"].append(r[tc.VAR_ANGLE])
                        cols["speed"].append(r[tc.VAR_SPEED])
                        cols["lane"].append(lane_code.get(r[tc.VAR_LANE_ID], 0))
            if progress is not None and (k % 100 == 0 or k == total):
                progress(k, total)
    finally:
        traci.close()
    return {k: np.frombuffer(v, dtype=np.int32 if v.typecode == "i" else np.float64).copy()
            for k, v in cols.items()}, tls_states, rec_steps


# ----------------------------------------------------------------------------------- drone view

def _tracks(rec: dict[str, np.ndarray], drivers, site: Site, cfg: SynthConfig, rng: np.random.Generator):
    """Samples inside the view, split into tracks (visible runs, broken by tracker losses)."""
    theta = np.radians(rec["angle"])
    length = drivers["length"][rec["veh"]]
    cx = rec["x"] - 0.5 * length * np.sin(theta)
    cy = rec["y"] - 0.5 * length * np.cos(theta)
    keep = site.frame.contains(cx, cy)
    rec = {k: v[keep] for k, v in rec.items()}
    rec["cx"], rec["cy"] = cx[keep], cy[keep]
    order = np.lexsort((rec["m"], rec["veh"]))
    rec = {k: v[order] for k, v in rec.items()}
    n = len(rec["m"])
    new = np.ones(n, dtype=bool)
    new[1:] = (rec["veh"][1:] != rec["veh"][:-1]) | (rec["m"][1:] != rec["m"][:-1] + 1)
    # Tracker losses: the vehicle vanishes for 0-0.6 s and comes back as a new carId.
    p_break = cfg.track_break_per_s * cfg.step_s
    breaks = np.flatnonzero((rng.random(n) < p_break) & ~new)
    drop = np.zeros(n, dtype=bool)
    for b in breaks:
        gap = int(rng.integers(0, 7))
        end = min(b + gap, n)
        drop[b:end] = True
        if end < n and not new[end]:
            new[end] = True
    rec = {k: v[~drop] for k, v in rec.items()}
    new = new[~drop]
    if len(new):
        new[0] = True
    track = np.cumsum(new) - 1
    # A track needs two samples to have a motion; single samples are tracker noise.
    sizes = np.bincount(track)
    ok = sizes[track] >= 2
    rec = {k: v[ok] for k, v in rec.items()}
    _, track = np.unique(track[ok], return_inverse=True)
    rec["track"] = track
    return rec


def _upsample(rec: dict[str, np.ndarray], step_frames: int):
    """Linear interpolation from the SUMO step to video frames, within each track."""
    n = len(rec["m"])
    has_next = np.zeros(n, dtype=bool)
    has_next[:-1] = rec["track"][1:] == rec["track"][:-1]
    reps = np.where(has_next, step_frames, 1)
    idx = np.repeat(np.arange(n), reps)
    j = np.arange(idx.size) - np.repeat(np.cumsum(reps) - reps, reps)
    nxt = np.where(j > 0, idx + 1, idx)
    frac = j / step_frames
    lerp = lambda v: v[idx] + frac * (v[nxt] - v[idx])  # noqa: E731
    dang = (rec["angle"][nxt] - rec["angle"][idx] + 180.0) % 360.0 - 180.0
    return {
        "frame": rec["m"][idx].astype(np.int64) * step_frames + j,
        "track": rec["track"][idx],
        "veh": rec["veh"][idx],
        "cx": lerp(rec["cx"]),
        "cy": lerp(rec["cy"]),
        "speed": np.maximum(lerp(rec["speed"]), 0.0),
        "heading": (rec["angle"][idx] + frac * dang) % 360.0,
        "lane": rec["lane"][idx],
    }


def _jitter_params(n_tracks: int, sigma: float, rng: np.random.Generator) -> list[tuple[np.ndarray, ...]]:
    """Smooth tracker jitter, per track and axis: three slow sinusoids (amplitude, frequency, phase)
    and the scale that makes their sum's std ~ sigma."""
    out = []
    for _ in range(2):
        amp = rng.uniform(0.5, 1.0, (n_tracks, 3))
        freq = rng.uniform(0.05, 0.35, (n_tracks, 3))
        phase = rng.uniform(0.0, 2 * math.pi, (n_tracks, 3))
        out.append((amp, freq, phase, sigma / np.sqrt((amp ** 2).sum(axis=1) / 2.0)))
    return out


def _jitter(params: list[tuple[np.ndarray, ...]], track: np.ndarray, t: np.ndarray) -> list[np.ndarray]:
    """The jitter (x, y) of samples of the given tracks at times t."""
    out = []
    for amp, freq, phase, norm in params:
        s = np.zeros_like(t)
        for i in range(3):
            s += amp[track, i] * np.sin(2 * math.pi * freq[track, i] * t + phase[track, i])
        out.append(s * norm[track])
    return out


def _car_ids(tracks: dict[str, np.ndarray], step_frames: int) -> np.ndarray:
    """carId of every track: in order of first appearance (then SUMO vehicle), like a tracker
    numbering new objects. A track's first video frame is its first sample's (the recording
    keeps it: a track has two samples, so it starts before the sample past the end)."""
    track = tracks["track"]
    n_tracks = int(track.max()) + 1 if len(track) else 0
    starts = np.flatnonzero(np.r_[True, track[1:] != track[:-1]]) if len(track) else np.zeros(0, dtype=np.int64)
    first = tracks["m"][starts].astype(np.int64) * step_frames
    veh_of = tracks["veh"][starts].astype(np.int64)
    rank = np.lexsort((veh_of, first))
    car_id = np.empty(n_tracks, dtype=np.int64)
    car_id[rank] = np.arange(1, n_tracks + 1)
    return car_id


def _citysim_rows(frames: dict[str, np.ndarray], car_id: np.ndarray, jitter, drivers, site: Site,
                  cfg: SynthConfig) -> pl.DataFrame:
    """The CitySim rows of some tracks' video frames, sorted by carId and frame."""
    fr = site.frame
    t = frames["frame"] / cfg.fps
    jx, jy = _jitter(jitter, frames["track"], t)
    cx, cy = frames["cx"] + jx, frames["cy"] + jy
    # The image border cuts what is recorded, jitter included.
    seen = fr.contains(cx, cy)
    frames = {k: v[seen] for k, v in frames.items()}
    cx, cy = cx[seen], cy[seen]
    th = np.radians(frames["heading"])
    ux, uy = np.sin(th), np.cos(th)  # SUMO frame, y north
    rx, ry = uy, -ux  # the driver's right
    half_l = 0.5 * drivers["length"][frames["veh"]]
    half_w = 0.5 * drivers["width"][frames["veh"]]
    points_m = {
        "carCenter": (cx, cy),
        "head": (cx + half_l * ux, cy + half_l * uy),
        "tail": (cx - half_l * ux, cy - half_l * uy),
        "boundingBox1": (cx + half_l * ux + half_w * rx, cy + half_l * uy + half_w * ry),
        "boundingBox2": (cx - half_l * ux + half_w * rx, cy - half_l * uy + half_w * ry),
        "boundingBox3": (cx - half_l * ux - half_w * rx, cy - half_l * uy - half_w * ry),
        "boundingBox4": (cx + half_l * ux - half_w * rx, cy + half_l * uy - half_w * ry),
    }
    data: dict[str, np.ndarray] = {"frameNum": frames["frame"], "carId": car_id[frames["track"]]}
    feet, geo = {}, {}
    for name, (x, y) in points_m.items():
        xf, yf = fr.sumo_to_ft(x, y)
        data[f"{name}X"], data[f"{name}Y"] = np.round(fr.ft_to_px(xf), 2), np.round(fr.ft_to_px(yf), 2)
        feet[f"{name}Xft"], feet[f"{name}Yft"] = np.round(xf, 3), np.round(yf, 3)
        lat, lon = fr.sumo_to_latlon(x, y)
        geo[f"{name}Lat"], geo[f"{name}Lon"] = np.round(lat, 8), np.round(lon, 8)
    data.update(feet)
    data.update(geo)
    data["speed"] = np.round(frames["speed"] / citysim.MPH_TO_MPS, 3)
    data["heading"] = np.round(frames["heading"], 2) % 360.0
    data["course"] = np.round(fr.heading_to_course(frames["heading"]), 2)
    data["laneId"] = frames["lane"].astype(np.int64)
    df = pl.DataFrame(data).select(citysim.ALL_COLUMNS)
    return df.sort("carId", "frameNum")


#: Video frames made and written at a time (about 80 MB of CSV): the 30 fps table of 48 columns is
#: never held whole, so that a long drop takes the memory of a short one (issue #14).
WRITE_ROWS = 200_000


def _write_trajectories(path: Path, tracks: dict[str, np.ndarray], drivers, site: Site, cfg: SynthConfig,
                        rng: np.random.Generator, n_frames: int, write_rows: int | None = None) -> tuple[int, int, int]:
    """trajectories.csv, carId by carId in runs of about `write_rows` video frames: the tracks'
    samples upsampled to video frames, jittered and written, each run sorted as the whole file
    is (by carId, then frame). Returns (trajectories, rows, trajectories on the study lanes)."""
    write_rows = write_rows or WRITE_ROWS
    step_frames = int(round(cfg.step_s * cfg.fps))
    car_id = _car_ids(tracks, step_frames)
    jitter = _jitter_params(len(car_id), cfg.position_noise_m, rng)
    # Video frames per track, roughly (upsampled samples), to cut the carIds into runs.
    sizes = np.bincount(tracks["track"], minlength=len(car_id)) * step_frames
    by_car = np.argsort(car_id)
    run_of_car = np.cumsum(sizes[by_car]) // max(1, write_rows)
    run_of_track = np.empty(len(car_id), dtype=np.int64)
    run_of_track[by_car] = run_of_car
    sample_run = run_of_track[tracks["track"]]
    cars = rows = study = 0
    with open(path, "wb") as f:
        for run in (np.unique(run_of_car) if len(car_id) else [None]):
            pick = sample_run == run if run is not None else np.zeros(0, dtype=bool)
            frames = _upsample({k: v[pick] for k, v in tracks.items()}, step_frames)
            keep = frames["frame"] < n_frames
            df = _citysim_rows({k: v[keep] for k, v in frames.items()}, car_id, jitter, drivers, site, cfg)
            df.write_csv(f, include_header=rows == 0 and f.tell() == 0)
            cars += df["carId"].n_unique()
            rows += df.height
            study += df.filter(pl.col("laneId").is_in(site.study_lane_ids))["carId"].n_unique()
    return cars, rows, study


def _signal_table(site: Site, tls_states: list[str], cfg: SynthConfig, rng: np.random.Generator):
    step_frames = int(round(cfg.step_s * cfg.fps))
    rows = []
    last_frame = len(tls_states) * step_frames - 1
    for group in site.signal_groups:
        seq = [SUMO_STATE_LETTER[s[group.link_indices[0]]] for s in tls_states]
        start = 0
        for m in range(1, len(seq) + 1):
            if m == len(seq) or seq[m] != seq[start]:
                end_frame = m * step_frames - 1 if m < len(seq) else last_frame
                rows.append((group.name, seq[start], start * step_frames, end_frame))
                start = m
    # A group's first interval is always kept: the log names every group from frame 0, and
    # the gaps fall inside the recording as they do in real logs.
    first = np.array([i == 0 or rows[i][0] != rows[i - 1][0] for i in range(len(rows))], dtype=bool)
    removed = (rng.random(len(rows)) < cfg.signal_gap_share) & ~first
    kept = [r for r, gone in zip(rows, removed) if not gone]
    df = pl.DataFrame(kept, schema={"signal_group": pl.String, "state": pl.String,
                                    "start_frame": pl.Int64, "end_frame": pl.Int64}, orient="row")
    return df.sort("signal_group", "start_frame"), int(removed.sum())


# ------------------------------------------------------------------------------------------ entry

def synthesize_drop(out_dir: Path, cfg: SynthConfig, root: DataRoot | None = None,
                    progress: Callable[[int, int], None] | None = None) -> SynthSummary:
    """Simulate and write one drop folder (trajectories.csv, signal_timing.csv, drop.json), atomically."""
    out_dir = Path(out_dir)
    root = root or DataRoot.resolve()
    site = get_site(cfg.site)
    step_frames = cfg.step_s * cfg.fps
    if abs(step_frames - round(step_frames)) > 1e-9:
        raise ValueError(f"step_s * fps must be a whole number of frames, got {step_frames}")
    net = build_network(site, root)
    rng = np.random.default_rng(cfg.seed)
    departs, moves, lanes = draw_demand(site, cfg, rng)
    drivers = draw_drivers(len(departs), rng, cfg.heavy_share)
    with atomic_dir(out_dir) as tmp:
        work = tmp / ".work"
        work.mkdir()
        routes = work / "routes.rou.xml"
        write_routes(routes, site, departs, moves, lanes, drivers)
        rec, tls_states, _ = _simulate(site, cfg, net, routes, progress)
        tracks = _tracks(rec, drivers, site, cfg, rng)
        del rec
        n_frames = len(tls_states) * int(round(step_frames))
        cars, rows, study = _write_trajectories(tmp / citysim.TRAJECTORIES_FILE, tracks, drivers, site, cfg, rng,
                                                n_frames)
        signal, removed = _signal_table(site, tls_states, cfg, rng)
        signal.write_csv(tmp / citysim.SIGNAL_TIMING_FILE)
        meta = {
            "drop_id": out_dir.name,
            "site": site.name,
            "fps": cfg.fps,
            "study_approach": site.default_study_approach(),
            "generator": {"name": "ilsg synth", "version": GENERATOR_VERSION,
                          "sumo": sumo_version(), "config": asdict(cfg)},
        }
        for f in work.iterdir():
            f.unlink()
        work.rmdir()
        # drop.json last: a drop is complete once it is there.
        (tmp / citysim.DROP_META_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return SynthSummary(out_dir, int(cars), int(rows), len(departs), int(study), signal.height, removed)
