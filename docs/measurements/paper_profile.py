"""How long `--profile paper` takes on this machine, stage by stage: each stage timed through the
project's own code paths at full size where that fits in minutes, else at full size for a fraction
of its steps / episodes / trials, and extrapolated to the whole stage with the arithmetic written
out in the output.

    .venv/bin/python docs/measurements/paper_profile.py --out docs/measurements/paper_profile.json

writes the JSON and, beside it, the Markdown table (`paper_profile.md`). `--into EARLIER.json
--stages 12` re-measures some rows into an earlier run's file (the same CPU only; the file then says
which rows were re-measured, when and on which code); `--stages 6 --home H --reuse-home --keep --crr
crr-v1` times the retraining rows alone, with the hyperparameters of a CRR already registered in H
(what `whole_variants.py` then runs whole, to check them). Everything is produced
under a scratch data root (`--home`, default /tmp/ilsg_paper_measure, emptied first), never the
checkout's `.ilsg/`. Nothing in the project is changed: the few timers below wrap methods of the
project's classes inside this process only (`Meter`), so that e.g. the gradient steps and the SUMO
curve evaluation of one `offline_version` call can be told apart.

Stages (the `paper` profile, `pipelines/profiles.py`):
  1 data      synthetic drop (synth_minutes) + ingest + MDP transitions + dataset, run fully
  2 tuning    one generation (tune_generation trials asked from the TPE study, split by batch size into
              ensembles as `models.tuning._run_group` does), a fraction of its steps at each rung's
              ensemble size, its first-rung SUMO evaluation at full size; a whole study's trials (their
              batch sizes and rungs: `--tune-study`, or `REFERENCE_STUDY`) priced at those steps, in
              generations the tuning workers take in turn
  3 training  CRR, BC, BCQ (`recipe.offline_version`, 2 epochs: cold and warm curve evaluation)
  4 td3       TD3 online (`recipe.online_version`), a fraction of its environment steps
  5 episodes  one shorter evaluation episode per kind of controller (`runs.evaluate`, eval_workers),
              scaled by simulated seconds to the episode counts of the gate and E1–E5; E6's decisions
  6 variants  E3 and E4 retraining (`recipe.offline_variants`, the real ensemble size), a fraction of steps
  7 report    experiment tables, report sections and the warehouse on the stage-5 episodes, scaled by rows
Every timing records the load average at its start and end: other processes share this 2-core machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import platform
import shutil
import subprocess
import sys
import time
import traceback
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

H = 3600.0


# ----------------------------------------------------------------------------------------- recording

def _family_model(machine: dict) -> str:
    """", family 26 model 2" where the record has the CPU's numbers (older JSON does not)."""
    if machine.get("cpu_family") is None:
        return ""
    return f", family {machine['cpu_family']} model {machine.get('cpu_model_number')}"


def machine_load() -> dict:
    up = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    return {"utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "loadavg_1_5_15": [round(x, 2) for x in os.getloadavg()], "uptime": up}


class Recorder:
    """The JSON being written: machine, profile, one entry per stage row; saved after every stage."""

    def __init__(self, out: Path):
        self.out = out
        self.data: dict = {"rows": {}, "errors": {}}
        self.written: list[str] = []  # the rows this run measured

    def save(self) -> None:
        self.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.data, indent=2, default=str) + "\n")
        tmp.replace(self.out)

    @contextmanager
    def timing(self, bucket: dict, name: str):
        """Time a block into bucket["timings"][name]: seconds, machine load at start and end."""
        entry = {"load_start": machine_load()}
        bucket.setdefault("timings", {})[name] = entry
        t0 = time.perf_counter()
        try:
            yield entry
        finally:
            entry["seconds"] = round(time.perf_counter() - t0, 3)
            entry["load_end"] = machine_load()
            print(f"    {name}: {entry['seconds']:.1f} s (load {entry['load_start']['loadavg_1_5_15'][0]} -> "
                  f"{entry['load_end']['loadavg_1_5_15'][0]})", flush=True)

    def row(self, key: str, stage: str, timed: str, timed_s: float, extrapolated_s: float, how: str,
            bucket: dict, **details) -> None:
        self.data["rows"][key] = {"stage": stage, "measured_utc": machine_load()["utc"],
                                  "code_version": self.data.get("code_version"), "what_was_timed": timed,
                                  "timed_s": round(timed_s, 2),
                                  "extrapolated_s": round(extrapolated_s, 1),
                                  "extrapolated_h": round(extrapolated_s / H, 3), "how": how,
                                  "timings": bucket.get("timings", {}), "details": details}
        self.written.append(key)
        print(f"  => {stage}: timed {timed_s:.1f} s -> {extrapolated_s / H:.2f} h", flush=True)
        self.save()

    def error(self, key: str, e: BaseException) -> None:
        self.data["errors"][key] = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-4000:]}
        print(f"  !! {key} failed: {type(e).__name__}: {e}", flush=True)
        self.save()


class Meter:
    """Accumulated wall time and call count of wrapped methods (in this process only), restorable."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.each: dict[str, list[float]] = defaultdict(list)
        self._undo: list = []

    def wrap(self, owner, attr: str, key: str) -> None:
        original = getattr(owner, attr)
        meter = self

        @functools.wraps(original)
        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return original(*a, **k)
            finally:
                dt = time.perf_counter() - t0
                meter.seconds[key] += dt
                meter.calls[key] += 1
                meter.each[key].append(dt)

        setattr(owner, attr, timed)
        self._undo.append((owner, attr, original))

    def reset(self) -> None:
        self.seconds.clear(), self.calls.clear(), self.each.clear()

    def restore(self) -> None:
        for owner, attr, original in reversed(self._undo):
            setattr(owner, attr, original)
        self._undo.clear()


def s(x: float) -> str:
    return f"{x:,.1f} s"


def h(x: float) -> str:
    return f"{x / H:,.2f} h"


# ------------------------------------------------------------------------------------------ context

@dataclasses.dataclass
class Ctx:
    rec: Recorder
    root: object
    profile: object
    args: argparse.Namespace
    meter: Meter
    ds: object = None
    versions: dict = dataclasses.field(default_factory=dict)
    #: From stage 3: a warm curve evaluation per member-episode, and the evaluator pool's start.
    curve_member_episode_s: float | None = None
    curve_pool_start_s: float | None = None
    #: From stage 5: scaled 3600-s episode costs per kind, and the evaluation it ran.
    episode_cost: dict = dataclasses.field(default_factory=dict)
    eval_result: object = None
    eval_specs: list = dataclasses.field(default_factory=list)


# ----------------------------------------------------------------------------------- 1: data

def stage_data(c: Ctx) -> None:
    from ilsg_assets.defs.mdp.assets import _state_figure
    from ilsg_assets.defs.mdp.resources import MdpResource
    from pipelines import lake
    from pipelines.drops.dataset import dataset_over_drops, write_dataset
    from pipelines.drops.ingest import DropMeta, ingest_drop
    from pipelines.drops.mdp import build_transitions
    from pipelines.drops.synth import SynthConfig, synthesize_drop

    p, root, b = c.profile, c.root, {}
    drop = f"synthetic_s{p.synth_seed}"
    cfg = MdpResource().config()  # what the mdp assets build with
    with c.rec.timing(b, f"synth {p.synth_minutes:g} min"):
        summary = synthesize_drop(root.landing / drop, SynthConfig(minutes=p.synth_minutes, seed=p.synth_seed), root)
    with c.rec.timing(b, "ingest (raw_drop)"):
        ingested = ingest_drop(root, drop)
    with c.rec.timing(b, "mdp_transitions (build + write)"):
        meta = DropMeta.from_manifest(lake.DROP_MANIFEST.read(root, drop))
        build = build_transitions(lake.RAW_TRAJECTORIES.read(root, drop), lake.RAW_SIGNAL_TIMING.read(root, drop),
                                  meta, cfg)
        lake.MDP_TRANSITIONS.write(root, drop, build.transitions)
        lake.MDP_ACCOUNTING.write(root, drop, build.accounting)
    with c.rec.timing(b, "mdp_transitions state figure"):
        _state_figure(root, drop, build.transitions)
    with c.rec.timing(b, "mdp_dataset"):
        c.ds = dataset_over_drops(root, [drop], cfg, p.name)
        write_dataset(root, c.ds)
    total = sum(t["seconds"] for t in b["timings"].values())
    csv = root.landing / drop / "trajectories.csv"
    c.rec.row("1_data", "1. synthetic drop + ingest + MDP dataset", f"all of it ({p.synth_minutes:g} min drop)", total,
              total, "run fully: timed = whole stage", b,
              drop_rows=summary.rows, trajectories=summary.trajectories, csv_bytes=csv.stat().st_size,
              raw_rows=ingested.drop.trajectories.height, transitions=build.transitions.height,
              episodes=c.ds.manifest["episodes"], control_zone=c.ds.manifest["control_zone"])


def load_dataset(c: Ctx) -> None:
    from pipelines.drops.dataset import read_dataset

    c.ds = read_dataset(c.root)


@contextmanager
def _captured(owner, attr: str, keep):
    """`owner.attr` wrapped so that `keep(result)` adds what it returns to the list this yields: the
    timings a training's workers measured, where the card the registry hands back cannot say
    (below). Inside this process only; put back on exit."""
    found, real = [], getattr(owner, attr)

    def capture(*a, **k):
        out = real(*a, **k)
        found.extend(keep(out))
        return out

    setattr(owner, attr, capture)
    try:
        yield found
    finally:
        setattr(owner, attr, real)


def captured_fits():
    """Each ensemble's fit as its worker timed it (`ensemble_pool.TrainedEnsemble.timing`, with its
    member count), as `train_ensembles` returns them: the cards cannot say (E4's variants that
    reuse a built dataset train to the same weights, and the registry gives them one version)."""
    from pipelines.learning import ensemble_pool

    return _captured(ensemble_pool, "train_ensembles",
                     lambda out: ({**t.timing(), "members": t.model.members} for t in out))


def captured_parts():
    """Each training's parts as their workers timed them (`recipe._in_parts`'s `training`): the card
    cannot say where training gives the weights of a version already registered (a reused data
    root, `--reuse-home`), since the registry then returns that version and its card with its own
    training's timings."""
    from pipelines.learning import recipe

    return _captured(recipe, "_in_parts", lambda out: [out[1]])


def untimed_members(fits: list[dict], members: int, root, other: str) -> None:
    """Refuse a retraining whose members were not all trained here: in a reused data root the
    registry may hold some already (`Registry.find_trained` returns their versions untrained), and
    their steps cannot be timed."""
    trained = sum(g["members"] for g in fits)
    if trained < members:
        raise RuntimeError(f"{members - trained} of the {members} members were already trained in {root.home} "
                           f"(`Registry.find_trained` reused their versions), so their steps cannot be timed: "
                           f"measure in a fresh --home, or with another {other}")


def both_busy(timings: list[dict]) -> tuple[float, float]:
    """Worker timings (`ensemble_pool.TrainedEnsemble.timing`): the share of their wall time in which
    every worker process was training, and that wall time (first start to last end)."""
    spans: dict[int, tuple[float, float]] = {}
    for t in timings:
        a, e = spans.get(t["pid"], (t["started"], t["ended"]))
        spans[t["pid"]] = (min(a, t["started"]), max(e, t["ended"]))
    wall = max(e for _, e in spans.values()) - min(a for a, _ in spans.values())
    if len(spans) < 2:
        return 0.0, wall
    overlap = min(e for _, e in spans.values()) - max(a for a, _ in spans.values())
    return max(0.0, overlap) / max(1e-9, wall), wall


# ----------------------------------------------------------------------------------- 2: tuning

#: A whole paper-profile study's finished trials (batch size, the last rung each reached), which the
#: tuning row prices at this machine's step costs unless `--tune-study` names another. They belong to
#: the study (its objective, the TPE sampler, the pruner, the order the generations report in), not
#: to the machine, so they hold on any CPU. The README's whole study ("Benchmarks").
REFERENCE_STUDY = Path(__file__).with_name("paper_study_zen5.json")


def study_summary(path: Path) -> dict:
    """The finished trials of a study (a journal file, or a summary written by `--save-tune-study`) in
    the order they were asked, each with its batch size and the rungs it was evaluated at."""
    if path.suffix == ".json":
        return json.loads(path.read_text())
    import optuna

    from models.tuning import FINISHED, rung_survival
    from pipelines.learning.studies import journal

    storage = journal(path)
    (name,) = optuna.get_all_study_names(storage)
    study = optuna.load_study(study_name=name, storage=storage)
    trials = sorted(study.get_trials(deepcopy=False, states=FINISHED), key=lambda t: t.number)
    return {"source": f"{path} (study {name!r})", "schedule": study.user_attrs.get("schedule"),
            "pruning": rung_survival(study),
            "trials": [{"number": t.number, "state": t.state.name, "batch_size": t.params["batch_size"],
                        "rungs": sorted(t.intermediate_values), "value": t.value,
                        "started_utc": t.datetime_start.isoformat(timespec="seconds"),
                        "finished_utc": t.datetime_complete.isoformat(timespec="seconds")} for t in trials]}


def study_reach(c: Ctx, rungs: list[int]) -> dict:
    """The study the tuning row spends (`--tune-study`, else `REFERENCE_STUDY`), refused when its
    schedule is not this profile's."""
    ref = study_summary(c.args.tune_study or REFERENCE_STUDY)
    if c.args.save_tune_study:
        c.args.save_tune_study.write_text(json.dumps(ref, indent=1) + "\n")
    if [r["epoch"] for r in ref["pruning"]["rungs"]] != rungs:
        raise SystemExit(f"the study's rungs {[r['epoch'] for r in ref['pruning']['rungs']]} are not this "
                         f"profile's {rungs}")
    return ref


def time_steps(model, data, steps: int, warm: int = 10) -> float:
    """Seconds per gradient step of `model`, after `warm` steps (first-call work left out)."""
    model.fit(data, warm)
    t0 = time.perf_counter()
    model.fit(data, steps)
    return (time.perf_counter() - t0) / steps


def stage_tuning(c: Ctx) -> None:
    import optuna

    from models.hardware import default_precision, precision_for
    from models.crr import CRR, CRRConfig
    from models.data import training_split
    from models.tuning import TuningConfig, _by_batch_size, _run_group, epochs_per_trial, group_ensemble, textbook_reach
    from pipelines.learning import recipe
    from pipelines.learning.studies import StudyStore

    p, b = c.profile, {}
    F = c.args.tune_steps
    cfg = TuningConfig(trials=p.tune_trials, seeds=p.tune_seeds, epochs=p.tune_epochs,
                       steps_per_epoch=p.tune_steps_per_epoch, generation=p.tune_generation,
                       min_epochs=p.tune_min_epochs, reduction_factor=p.tune_reduction_factor)
    rungs, eta = cfg.rungs(), cfg.reduction_factor
    ref = study_reach(c, rungs)
    reach = [r["share"] for r in ref["pruning"]["rungs"]]  # models.tuning.rung_survival's
    precision = precision_for(CRR)
    data = training_split(c.ds)
    name = recipe.study_name(c.ds, p)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name=name, storage=StudyStore(c.root).storage(name, trials=cfg.trials),
                                direction="maximize", load_if_exists=True,
                                sampler=optuna.samplers.TPESampler(seed=0), pruner=cfg.pruner())
    trials = [study.ask() for _ in range(cfg.generation)]
    groups = _by_batch_size(trials)
    # One rung of F steps: `_run_group` trains it, evaluates every member (the real evaluation), tells.
    frac = dataclasses.replace(cfg, epochs=1, min_epochs=1, steps_per_epoch=F)
    evals: list[float] = []
    per_group = []
    with recipe._evaluator(c.root, p, c.ds, p.tune_eval_episodes) as evaluate:
        # The evaluator's worker pool starts on its first call, once per study (`tune_crr`): start it
        # here on a one-member model, so that the generation's evaluations are timed warm.
        with c.rec.timing(b, f"evaluator pool start + {p.tune_eval_episodes} episodes of a 1-member model") as tw:
            evaluate(CRR(CRRConfig(seeds=(0,)), data.inputs, precision=precision))
        pool_warmup = tw["seconds"]

        def timed_evaluate(model):
            t0 = time.perf_counter()
            try:
                return evaluate(model)
            finally:
                evals.append(time.perf_counter() - t0)

        for batch_size, group in sorted(groups.items()):
            before = len(evals)
            with c.rec.timing(b, f"ensemble batch {batch_size}: {len(group)} trials x {cfg.seeds} seeds, "
                                 f"{F} steps + evaluation") as t:
                _run_group(study, group, batch_size, data, frac, timed_evaluate, CRRConfig(), [], precision)
            ev = sum(evals[before:])
            per_group.append({"batch_size": batch_size, "trials": len(group), "members": len(group) * cfg.seeds,
                              "steps": F, "group_s": t["seconds"], "eval_s": round(ev, 2),
                              "train_s": round(t["seconds"] - ev, 2),
                              "member_episodes": len(group) * cfg.seeds * p.tune_eval_episodes})
    # A step of each batch size's ensemble as it is at each rung: the generation's trials of that batch
    # size expected there (`reach`, whole trials timed, at least one), so that later rungs pay the dearer
    # per-member step of a smaller ensemble.
    by_bs = dict(sorted(groups.items()))
    steps_at: dict[int, list[dict]] = {}
    for batch_size in sorted({t["batch_size"] for t in ref["trials"]} | set(by_bs)):
        group = by_bs.get(batch_size) or next(iter(by_bs.values()))[:1]  # another's settings at this batch size
        steps_at[batch_size] = []
        for k, r in enumerate(reach):
            expected = len(by_bs.get(batch_size, [])) * r
            n = max(1, min(len(group), round(expected)))
            config, params = group_ensemble(group[:n], batch_size, cfg.seeds, CRRConfig())
            with c.rec.timing(b, f"ensemble batch {batch_size} at rung {rungs[k]}: {n} trials x {cfg.seeds} seeds, "
                                 f"{F} steps (after 10)") as t:
                per_step = time_steps(CRR(config, data.inputs, member_params=params, precision=precision), data, F)
            steps_at[batch_size].append({"epoch": rungs[k], "timed_trials": n, "s_per_step": round(per_step, 5),
                                         "s_per_trial_step": round(per_step / n, 5)})
    # Tuning workers (`tune_workers` processes, one torch thread each) run a generation each, side by
    # side: the same ensembles trained here in that many processes at once give the slowdown of a
    # step when the other core is busy too.
    W, slow, pool = p.tune_workers, 1.0, None
    if W > 1:
        from pipelines.learning.ensemble_pool import EnsembleJob, train_ensembles

        ensembles = [group_ensemble(g, bs, cfg.seeds, CRRConfig()) for bs, g in sorted(groups.items())]
        jobs = [(EnsembleJob("crr", config, data.inputs, precision, F, member_params=params), data)
                for config, params in ensembles]
        with c.rec.timing(b, f"the generation's {len(jobs)} ensembles, {F} steps, in {W} worker processes at once") as tp:
            trained = train_ensembles(jobs, W)
        pooled = [t_.timing() for t_ in trained]
        slow = sum(t_["fit_s"] for t_ in pooled) / sum(g["train_s"] for g in per_group)
        both, _ = both_busy(pooled)
        pool = {"workers": W, "ensembles": pooled, "slowdown": round(slow, 3), "both_busy": round(both, 3),
                "wall_s": round(tp["seconds"], 2)}
    n_gen = sum(g["trials"] for g in per_group)
    # The study's trials priced here: each trial's rungs at its batch size's per-trial step there, in
    # generations of the profile's size in the order they were asked, which the workers take in turn
    # as each gets free (a worker idles while the other ends a long generation: the makespan).
    rung_epochs = [rungs[0]] + [rungs[k] - rungs[k - 1] for k in range(1, len(rungs))]

    def trial_s(t: dict) -> float:
        return sum(rung_epochs[k] * cfg.steps_per_epoch * steps_at[t["batch_size"]][k]["s_per_trial_step"]
                   for k, r in enumerate(rungs) if r in t["rungs"])

    study_trials = ref["trials"]
    scale = cfg.trials / len(study_trials)  # a study of another size: its trials stand for the profile's
    gens = [study_trials[i:i + cfg.generation] for i in range(0, len(study_trials), cfg.generation)]
    gen_s = [sum(trial_s(t) for t in g) * scale for g in gens]
    train_serial = sum(gen_s)
    clocks = [0.0] * W
    for x in gen_s:
        clocks[clocks.index(min(clocks))] += x * slow
    train_total = max(clocks)
    exp_epochs = ref["pruning"]["epochs_per_trial"]
    textbook_epochs = epochs_per_trial(rungs, textbook_reach(rungs, eta))
    eval_sum = sum(g["eval_s"] for g in per_group)
    per_trial_rung_eval = eval_sum / n_gen
    exp_evals = sum(reach)
    eval_total = cfg.trials * exp_evals * per_trial_rung_eval + pool_warmup
    timed = sum(t["seconds"] for t in b["timings"].values())
    by_size = {bs: sum(t["batch_size"] == bs for t in study_trials) for bs in steps_at}
    epochs_by_size = {bs: sum(max(t["rungs"]) for t in study_trials if t["batch_size"] == bs) / max(1, n)
                      for bs, n in by_size.items()}
    groups_str = ", ".join(f"{g['batch_size']}: {g['trials']} trials" for g in per_group)
    reach_str = ", ".join(f"{r:.0%} at epoch {e}" for e, r in zip(rungs, reach))
    size_str = ", ".join(f"{bs}: {n} trials, {epochs_by_size[bs]:.1f} epochs each" for bs, n in by_size.items())
    step_str = "; ".join(f"{bs}: " + "/".join(f"{x['s_per_trial_step'] * 1e3:.1f}" for x in xs)
                         for bs, xs in steps_at.items())
    how = (f"generation of {n_gen} trials (TPE seed 0) -> {len(per_group)} ensembles by batch size "
           f"({groups_str}), each run through models.tuning._run_group for {F} steps with its SUMO evaluation at "
           f"full size ({n_gen} trials x {cfg.seeds} seeds x {p.tune_eval_episodes} episodes = "
           f"{n_gen * cfg.seeds * p.tune_eval_episodes} episodes, {p.eval_workers} workers: {s(eval_sum)} -> "
           f"{per_trial_rung_eval:.1f} s per trial-rung). The trials priced are a whole study's "
           f"({ref['source']}, {len(study_trials)} finished): {reach_str} (the textbook 1/{eta} per rung: "
           f"{textbook_epochs:.1f} epochs per trial, this study {exp_epochs:.1f}); by batch size {size_str}. "
           f"Per-trial step at each rung's ensemble size (the generation's trials of that batch size expected "
           f"there, whole trials, {F} steps timed after 10), ms at rungs {rungs}: {step_str}. Each trial = its "
           f"rungs' epochs x {cfg.steps_per_epoch} steps x that step; the study's trials in generations of "
           f"{cfg.generation} in the order asked: " + ", ".join(s(x) for x in gen_s)
           + f" = {s(train_serial)} in one process"
           + (f"; x {slow:.2f} in {W} tuning workers side by side (the generation's ensembles trained in {W} "
              f"processes at once against alone, both busy {pool['both_busy']:.0%} of the time)" if pool else "")
           + f", the workers taking generations in turn as each gets free: busiest {s(train_total)}"
           + (f" (the other {s(min(clocks))}, idle the rest)" if W > 1 else "")
           + f". Evaluation {cfg.trials} trials x {exp_evals:.2f} rung evaluations x {per_trial_rung_eval:.1f} s + "
           f"the evaluator's start once ({s(pool_warmup)}, timed with {p.tune_eval_episodes} episodes of a "
           f"1-member model) = {s(eval_total)}, counted as in one process (each worker's 2 SUMO workers share the "
           f"same 2 cores). Total {h(train_total + eval_total)}. Precision {precision} "
           f"(models.hardware.default_precision() = {default_precision()}). Not counted: later epochs slower than "
           "the first timed, and trained policies' evaluations longer than a fresh one's.")
    c.rec.row("2_tuning", "2. tuning (Optuna, 100 trials)",
              f"1 generation: {F} steps per ensemble at each rung's size + full first-rung evaluation; a whole "
              f"study's {len(study_trials)} trials priced", timed, train_total + eval_total, how, b, groups=per_group,
              steps_at=steps_at, rungs=rungs, reach=reach, study=ref["source"], trials_by_batch_size=by_size,
              expected_epochs_per_trial=exp_epochs, textbook_epochs_per_trial=textbook_epochs,
              expected_rung_evals_per_trial=exp_evals, generation_train_s=gen_s, worker_train_s=clocks,
              train_s=train_total, train_serial_s=train_serial, tune_workers=W, workers_pool=pool,
              eval_s=eval_total, precision=precision, default_precision=default_precision(),
              generations=len(gens))


# ----------------------------------------------------------------------------------- 3: training

def stage_training(c: Ctx) -> None:
    from models.algorithm import Algorithm
    from models.hardware import precision_for
    from models import algorithm_class
    from pipelines.evaluation.training_episodes import CurveEvaluator
    from pipelines.learning import recipe

    p = c.profile
    m = c.meter
    m.wrap(Algorithm, "fit", "fit")
    m.wrap(CurveEvaluator, "__call__", "curve")
    try:
        for algo, steps in (("crr", c.args.crr_steps), ("bc", c.args.bc_steps), ("bcq", c.args.bcq_steps)):
            b = {}
            m.reset()
            try:
                with captured_parts() as trainings, c.rec.timing(
                        b, f"{algo}: offline_version {steps} steps x {p.train_seeds} seeds, 2 epochs "
                           f"(each + {p.train_eval_episodes} curve episodes x {p.train_seeds} members)") as t:
                    run, card = recipe.offline_version(c.root, p, c.ds, algo, steps=steps, epochs=2)
            except Exception as e:  # noqa: BLE001
                c.rec.error(f"3_train_{algo}", e)
                continue
            c.versions[algo] = card["version"]
            # This run's parts, not the card's: a version already registered keeps its own timings.
            parts = (trainings[-1] or {}).get("parts") if trainings else None
            if parts:
                # Seeds trained in parts side by side (`recipe.seed_parts`), each timed in its worker:
                # fit and per-epoch curve seconds; the stage lasts as long as its slowest part.
                per_part = []
                for q in parts:
                    cold_q, warm_q = q["curve_s"][0], q["curve_s"][-1]
                    total_q = (q["fit_s"] / steps * p.train_steps + warm_q * p.train_epochs + max(0.0, cold_q - warm_q))
                    per_part.append((total_q, q))
                slowest = max(per_part, key=lambda x: x[0])[1]
                fit_s, ev = slowest["fit_s"], slowest["curve_s"]
                cold, warm = ev[0], ev[-1]
                wall = max(q["ended"] for q in parts) - min(q["started"] for q in parts)
                other = t["seconds"] - wall
                eval_workers = max(1, p.eval_workers // len(parts))
                layout = (f"{len(parts)} parts of " + " + ".join(str(len(q['seeds'])) for q in parts) + " seeds in "
                          f"{len(parts)} worker processes side by side, each with its own curve episodes "
                          f"({eval_workers} worker(s)); the slowest part's")
                eval_members = len(slowest["seeds"])
            else:
                fit_s, ev = m.seconds["fit"], m.each["curve"]
                cold, warm = ev[0], ev[-1]
                other = t["seconds"] - fit_s - sum(ev)
                layout, eval_workers, eval_members = f"{p.train_seeds} seeds (one ensemble)", p.eval_workers, p.train_seeds
            per_step = fit_s / steps
            if algo == "crr":
                c.curve_member_episode_s, c.curve_pool_start_s = warm / (eval_members * p.train_eval_episodes), \
                    max(0.0, cold - warm)
            train_total = per_step * p.train_steps
            eval_total = warm * p.train_epochs + max(0.0, cold - warm)
            total = train_total + eval_total + other
            how = (f"{steps:,} of {p.train_steps:,} steps x {layout} = {s(fit_s)} -> "
                   f"{per_step:.4f} s/step x {p.train_steps:,} = {h(train_total)}; one epoch's curve evaluation "
                   f"({p.train_eval_episodes} episodes x {eval_members} members, {eval_workers} worker(s)) "
                   f"timed warm = {s(warm)} (cold, with the worker pool's start: {s(cold)}) x {p.train_epochs} epochs "
                   f"+ pool start {s(max(0.0, cold - warm))} = {h(eval_total)}; worker start, registration etc. "
                   f"{s(other)}; total {h(total)}. Precision {precision_for(algorithm_class(algo))}.")
            c.rec.row(f"3_train_{algo}", f"3. final training {algo.upper()}",
                      f"{steps:,} steps x {p.train_seeds} seeds + 2 curve evaluations", t["seconds"], total, how, b,
                      fit_s=fit_s, steps=steps, s_per_step=per_step, eval_calls_s=ev, version=card["version"],
                      train_s=train_total, eval_s=eval_total)
    finally:
        m.restore()


# ----------------------------------------------------------------------------------- 4: TD3

def _td3_part(home: str, seeds: tuple[int, ...], n: int, start: int, register: bool) -> dict:
    """In a worker process of one torch thread, as `recipe.online_version` trains a part: TD3 on
    `seeds` for `n` env steps, its environment's and updates' calls metered (in this process);
    registered if `register` (stage 5 times its episodes)."""
    import torch

    torch.set_num_threads(1)
    from models.algorithm import Algorithm
    from models.td3 import TD3
    from pipelines.drops.dataset import read_dataset
    from pipelines.learning import recipe
    from pipelines.paths import DataRoot
    from pipelines.profiles import get_profile
    from pipelines.simulation.gym_env import SpeedGuidanceEnv

    m = Meter()
    m.wrap(SpeedGuidanceEnv, "reset", "reset")
    m.wrap(SpeedGuidanceEnv, "step", "step")
    m.wrap(TD3, "update", "update")
    m.wrap(Algorithm, "act", "act")
    root = DataRoot(Path(home))
    prof = replace(get_profile("paper"), td3_start_steps=start)
    ds = read_dataset(root)  # once, as the parent's asset does: not part of the loop's cost
    started, t0 = time.time(), time.perf_counter()
    run, card = recipe.online_version(root, prof, ds, steps=n, eval_episodes=0, seeds=seeds, workers=1,
                                      register=register)
    return {"seeds": list(seeds), "wall_s": time.perf_counter() - t0, "started": started, "ended": time.time(),
            "pid": os.getpid(), "version": card["version"] if card else None,
            "seconds": dict(m.seconds), "calls": dict(m.calls), "batch": run.model.config.batch_size}


def stage_td3(c: Ctx) -> None:
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp

    from pipelines.learning.recipe import seed_parts

    p, b = c.profile, {}
    n, start = c.args.td3_steps, c.args.td3_start
    parts = seed_parts(tuple(range(p.train_seeds)), p.train_workers)
    with c.rec.timing(b, f"td3: {n} env steps of the seed parts {[list(x) for x in parts]} side by side in "
                         f"{len(parts)} processes ({start} random first), no evaluation") as t:
        with ProcessPoolExecutor(len(parts), mp_context=mp.get_context("spawn")) as pool:
            timed = list(pool.map(_td3_part, [str(c.root.home)] * len(parts), parts, [n] * len(parts),
                                  [start] * len(parts), [k == 0 for k in range(len(parts))]))
    c.versions["td3"] = timed[0]["version"]  # the first part, for stage 5's episode timing
    N, S = p.td3_env_steps, p.td3_start_steps
    rows, texts = [], []
    for part in timed:
        sec, calls, E = part["seconds"], part["calls"], len(part["seeds"])
        step_c, reset_c = sec["step"] / calls["step"], sec["reset"] / calls["reset"]
        mean_len = calls["step"] / calls["reset"]
        upd_c = sec.get("update", 0.0) / max(1, calls.get("update", 0))
        act_c = sec.get("act", 0.0) / max(1, calls.get("act", 0))
        other_c = (part["wall_s"] - sum(sec.values())) / calls["step"]
        env_full, updates_full, acts_full = E * N, N - max(S + 1, part["batch"]) + 1, E * (N - S)
        resets_full = env_full / mean_len
        eval_s = 0.0
        if c.curve_member_episode_s is not None:
            eval_s = c.curve_member_episode_s * E * p.train_eval_episodes
        costs = {"env steps": env_full * step_c, "resets": resets_full * reset_c, "updates": updates_full * upd_c,
                 "policy actions": acts_full * act_c, "loop overhead": env_full * other_c, "final evaluation": eval_s}
        rows.append({**part, "parts_s": costs, "total_s": sum(costs.values()), "mean_episode_steps": mean_len})
        texts.append(f"seeds {part['seeds']}: env.step {step_c * 1e3:.1f} ms x {E} x {N:,} = {h(costs['env steps'])}; "
                     f"env.reset {reset_c:.2f} s every {mean_len:.0f} steps -> {resets_full:,.0f} resets = "
                     f"{h(costs['resets'])}; {calls.get('update', 0)} batched updates of {E} members timed, "
                     f"{upd_c * 1e3:.0f} ms x ({N:,} - max({S:,} + 1, {part['batch']}) + 1 = {updates_full:,}) = "
                     f"{h(costs['updates'])}; policy actions {act_c * 1e3:.2f} ms x {acts_full:,} = "
                     f"{h(costs['policy actions'])}; loop overhead {other_c * 1e3:.2f} ms/step = "
                     f"{h(costs['loop overhead'])}; final evaluation {s(eval_s)}; total {h(sum(costs.values()))}")
    busiest = max(rows, key=lambda r: r["total_s"])
    share, span = both_busy(rows)
    pool_start = t["seconds"] - span
    total = busiest["total_s"] + max(0.0, pool_start) + (c.curve_pool_start_s or 0.0)
    how = (f"{n} of {N:,} env steps per seed ({start} random) of the {len(parts)} seed parts (`recipe.seed_parts`, "
           f"train_workers = {p.train_workers}), each timed in its own process of one torch thread, side by side "
           f"(both busy {share:.0%} of {s(span)}), its calls metered there: " + "; ".join(texts)
           + f". The busiest part's {h(busiest['total_s'])} + the processes' start {s(max(0.0, pool_start))} "
           f"= {h(total)}.")
    c.rec.row("4_td3", "4. TD3 online", f"{n}/{N:,} env steps x {p.train_seeds} seeds in {len(parts)} parts",
              t["seconds"], total, how, b, parts=rows)


# ----------------------------------------------------------------------------------- 5: episodes

def episode_counts(p, e4_variants: int, e3_variants: int, e1_methods: int) -> dict:
    from pipelines.experiments.e5_robustness import faults

    return {"gate": 2 * p.eval_seeds, "e1": e1_methods * p.eval_seeds,
            "e2": len(p.mprs) * len(p.volumes) * p.eval_seeds, "e3": e3_variants * p.eval_seeds,
            "e4": e4_variants * p.eval_seeds, "e5": len(faults(p)) * p.eval_seeds}


def stage_episodes(c: Ctx) -> None:
    import polars as pl

    from pipelines.evaluation.runs import EpisodeSpec, base_scenario, evaluate
    from pipelines.experiments.common import Inputs
    from pipelines.experiments.e3_ablations import ABLATIONS
    from pipelines.experiments.e4_reward_weights import weight_grid
    from pipelines.experiments.e5_robustness import faults
    from pipelines.experiments.e6_decision_time import sample_states, time_decisions
    from pipelines.methods import METHODS
    from pipelines.simulation.controllers import make_controller

    p, b = c.profile, {}
    D = c.args.episode_s
    zone = c.ds.manifest["control_zone"]["start_m"]
    base = replace(base_scenario(p, zone), duration_s=D)
    crr = c.versions.get("crr")
    if crr is None:
        raise RuntimeError("stage 5 needs the CRR version registered in stage 3")
    pol = {k: f"policy:{v}" for k, v in c.versions.items()}
    want = [("mpc", "mpc", 1.0, "medium"), ("idm", "idm", 1.0, "medium"), ("glosa", "glosa", 1.0, "medium"),
            *[(f"{a}", pol[a], 1.0, "medium") for a in ("crr", "bc", "bcq", "td3") if a in pol],
            ("crr@high", pol["crr"], 1.0, "high"), ("crr@low", pol["crr"], 1.0, "low"),
            ("crr@mpr0.5", pol["crr"], 0.5, "medium"), ("crr@mpr0", pol["crr"], 0.0, "medium")]
    specs = [EpisodeSpec(ctl, replace(base, mpr=mpr, volume=vol), label=lab) for lab, ctl, mpr, vol in want]
    with c.rec.timing(b, f"runs.evaluate: {len(specs)} episodes of {D:g} s (warm-up {base.warmup_s:g} s) in "
                         f"{p.eval_workers} workers") as t:
        result = evaluate(specs, c.root, workers=p.eval_workers)
    c.eval_result, c.eval_specs = result, specs
    per = {}
    for (lab, _, mpr, vol), r in zip(want, result.decisions.iter_rows(named=True)):
        per[lab] = {"wall_s": r["wall_s"], "decisions": r["decisions"], "decision_time_s": r["decision_time_s"],
                    "mpr": mpr, "volume": vol, "scaled_3600_s": r["wall_s"] * p.eval_duration_s / D}
    serial = sum(v["wall_s"] for v in per.values())
    parallelism = serial / t["seconds"]
    cost = {k: v["scaled_3600_s"] for k, v in per.items()}
    c.episode_cost = cost
    W = p.eval_workers

    def crr_at(mpr: float, vol: str) -> float:
        """CRR at (mpr, volume): the medium-volume curve over MPR (0, 0.5, 1; linear between), times the
        volume's ratio at MPR 1."""
        pts = [(0.0, cost["crr@mpr0"]), (0.5, cost["crr@mpr0.5"]), (1.0, cost["crr"])]
        lo = max(x for x in pts if x[0] <= mpr)
        hi = min(x for x in pts if x[0] >= mpr)
        med = lo[1] if hi[0] == lo[0] else lo[1] + (hi[1] - lo[1]) * (mpr - lo[0]) / (hi[0] - lo[0])
        ratio = {"medium": 1.0, "high": cost["crr@high"] / cost["crr"], "low": cost["crr@low"] / cost["crr"]}[vol]
        return med * ratio

    e1 = [m for m in METHODS]
    learned_cost = {a: cost.get(a, cost["crr"]) for a in ("crr", "bc", "bcq", "td3")}
    n = episode_counts(p, len(weight_grid(p)), len(ABLATIONS), len(e1))
    e2_serial = sum(crr_at(m_, v) for m_ in p.mprs for v in p.volumes) * p.eval_seeds
    exps = {
        "gate": (n["gate"], (cost["crr"] + cost["idm"]) * p.eval_seeds,
                 f"(crr + idm) x {p.eval_seeds} seeds = ({cost['crr']:.0f} + {cost['idm']:.0f}) x {p.eval_seeds}"),
        "e1": (n["e1"], sum({**learned_cost, "mpc": cost["mpc"], "glosa": cost["glosa"], "idm": cost["idm"]}[m_]
                            for m_ in e1) * p.eval_seeds,
               f"({' + '.join(f'{m_} {({**learned_cost, **cost})[m_]:.0f}' for m_ in e1)}) x {p.eval_seeds} seeds"),
        "e2": (n["e2"], e2_serial,
               f"{len(p.mprs)} MPRs x {len(p.volumes)} volumes x {p.eval_seeds} seeds, each CRR at its MPR (medium "
               f"volume: MPR 0 {cost['crr@mpr0']:.0f}, 0.5 {cost['crr@mpr0.5']:.0f}, 1 {cost['crr']:.0f} s, linear "
               f"between) x its volume's ratio at MPR 1 (low {cost['crr@low'] / cost['crr']:.2f}, high "
               f"{cost['crr@high'] / cost['crr']:.2f})"),
        "e3": (n["e3"], n["e3"] * cost["crr"], f"{len(ABLATIONS)} variants x {p.eval_seeds} seeds x crr {cost['crr']:.0f}"),
        "e4": (n["e4"], n["e4"] * cost["crr"], f"{len(weight_grid(p))} weight pairs x {p.eval_seeds} seeds x crr "
                                                f"{cost['crr']:.0f}"),
        "e5": (n["e5"], n["e5"] * cost["crr"], f"{len(faults(p))} faults x {p.eval_seeds} seeds x crr {cost['crr']:.0f} "
                                                "(a fault changes what the policy sees, not the simulation's cost)"),
    }
    common = (f"one episode per kind timed at {D:g} s of simulation ({D - base.warmup_s:g} s after the "
              f"{base.warmup_s:g} s warm-up), scaled x {p.eval_duration_s:g}/{D:g}: "
              + ", ".join(f"{k} {v['wall_s']:.1f} -> {v['scaled_3600_s']:.0f} s" for k, v in per.items())
              + f"; {len(specs)} episodes took {s(t['seconds'])} in {W} workers for {s(serial)} of episode time "
              f"(parallelism {parallelism:.2f} of {W})")
    titles = {"gate": "5. promotion gate (champion)", "e1": "5. E1 methods", "e2": "5. E2 mixed traffic",
              "e3": "5. E3 ablations: SUMO episodes", "e4": "5. E4 reward weights: SUMO episodes",
              "e5": "5. E5 robustness"}
    share = t["seconds"] / len(exps)
    for k, (count, serial_s, arith) in exps.items():
        total = serial_s / W
        how = f"{count} episodes of {p.eval_duration_s:g} s: {arith} = {s(serial_s)} of episodes / {W} workers = {h(total)}"
        c.rec.row(f"5_{k}", titles[k], f"{count} episodes counted; costs from the shared timing (below)",
                  share, total, how, b if k == "gate" else {}, episodes=count, serial_s=serial_s,
                  shared_timing="5_gate")
    c.rec.data["episode_timing"] = {"how": common, "per_kind": per, "parallelism": parallelism,
                                    "wall_s": t["seconds"], "note": "timed_s of the E rows is this one timing split evenly"}
    c.rec.save()
    print("  " + common, flush=True)

    # E6: decisions one at a time.
    b6 = {}
    k = c.args.decisions
    prof = replace(p, decision_samples=k)
    states = sample_states(Inputs(c.root, prof, c.ds, crr))
    with c.rec.timing(b6, f"e6: {k:,} decisions each, crr and mpc") as t6:
        times = time_decisions({"crr": make_controller(f"policy:{crr}", c.root), "mpc": make_controller("mpc", c.root)},
                               states)
    total = t6["seconds"] * p.decision_samples / k
    means = times.group_by("method").agg(pl.col("time_ms").mean()).to_dicts()
    c.rec.row("5_e6", "5. E6 decision time", f"{k:,} of {p.decision_samples:,} decisions x (crr, mpc)", t6["seconds"],
              total, f"{s(t6['seconds'])} x {p.decision_samples:,}/{k:,} = {s(total)} (mean ms per decision: "
              + ", ".join(f"{r['method']} {r['time_ms']:.2f}" for r in means) + ")", b6, mean_ms=means)


# ----------------------------------------------------------------------------------- 6: variants

def stage_variants(c: Ctx) -> None:
    from dataclasses import replace as dc_replace

    from models.registry import Registry
    from pipelines.drops.dataset import build_dataset, variant_table, write_dataset
    from pipelines.drops.mdp import build_transitions
    from pipelines.experiments import e3_ablations, e4_reward_weights
    from pipelines.experiments.common import Inputs
    from pipelines.experiments.variants import _raw_drops, has_champions_mdp
    from pipelines.learning import recipe

    p = c.profile
    crr = c.versions.get("crr")
    if crr is None:
        raise RuntimeError("stage 6 needs the CRR version registered in stage 3, or --crr VERSION "
                           "(the champion's hyperparameters)")
    inputs = Inputs(c.root, p, c.ds, crr)
    champion = Registry(c.root).card(crr)
    params = {k: v for k, v in champion["hyperparameters"].items() if k not in ("seeds", "device")}
    params["hidden"] = tuple(params["hidden"])
    base_cfg = inputs.mdp
    b0 = {}
    with c.rec.timing(b0, "variants._raw_drops (read the raw lake once)"):
        raw = _raw_drops(inputs)
    raw_s = b0["timings"]["variants._raw_drops (read the raw lake once)"]["seconds"]
    e3, e4 = e3_ablations.retrained_variants(inputs), e4_reward_weights.retrained_variants(inputs)
    # The variants the run does not train: on this profile the variants train as long as the
    # champion (ablation_train_steps = train_steps) with its hyperparameters and seeds, so the one
    # with the champion's own MDP (E3's full model, E4's cell (1, 1)) is the champion's version
    # (`Registry.find_trained`); here, at a fraction of the steps, it would not be found, so it is
    # left out rather than timed.
    same_spec = p.ablation_train_steps == p.train_steps
    reused = {key: sorted(n for n, v in group.items() if same_spec and has_champions_mdp(inputs, v))
              for key, group in (("6_e3", e3), ("6_e4", e4))}
    e3 = {n: v for n, v in e3.items() if n not in reused["6_e3"]}
    e4 = {n: v for n, v in e4.items() if n not in reused["6_e4"]}
    for key, title, variants, steps, builds in (("6_e3", f"6. E3 retraining ({len(e3)} ablations)", e3, c.args.e3_steps,
                                                 len(e3)),
                                                ("6_e4", "6. E4 retraining (reward grid)", e4, c.args.e4_steps,
                                                 min(len(e4), c.args.e4_builds))):
        b = {"timings": dict(b0["timings"])}
        datasets, build_s = {}, []
        try:
            for i, (name, v) in enumerate(variants.items()):
                if i >= builds:  # the same transitions and reward shape as a built one: its cost is known
                    datasets[name] = datasets[list(variants)[i % builds]]
                    continue
                with c.rec.timing(b, f"build + write variant dataset {name}") as tb:
                    reward = dc_replace(base_cfg.reward, w1=v["w1"], w2=v["w2"], w3=v["w3"])
                    cfg = dc_replace(base_cfg, reward=reward).variant(v["mdp_variant"])
                    parts = {d: build_transitions(t, s_, meta, cfg).transitions for d, (t, s_, meta, _) in raw.items()}
                    datasets[name] = build_dataset(parts, {d: hh for d, (*_, hh) in raw.items()}, cfg, p.name,
                                                   inputs.dataset.manifest.get("site"))
                    write_dataset(c.root, datasets[name], variant_table(name))
                build_s.append(tb["seconds"])
            members = len(variants) * p.train_seeds
            with captured_fits() as ensembles, c.rec.timing(
                    b, f"offline_variants: {len(variants)} variants x {p.train_seeds} seeds = {members} members, "
                       f"{steps} steps in {p.train_workers} worker processes, then {len(variants)} registrations") as t:
                cards = recipe.offline_variants(c.root, p, datasets, params=params, steps=steps)
            untimed_members(ensembles, members, c.root, "--e3-steps / --e4-steps")
        except Exception as e:  # noqa: BLE001
            c.rec.error(key, e)
            continue
        # Seconds per step summed per worker process; the stage's training is the busiest worker's.
        per_worker = defaultdict(list)
        for g in ensembles:
            per_worker[g["pid"]].append(g)
        worker_s_per_step = {pid: sum(g["fit_s"] for g in gs) / steps for pid, gs in per_worker.items()}
        per_step = max(worker_s_per_step.values())
        # How much of the fitting ran with both workers busy (the figure is for that case).
        both, fit_wall = both_busy(ensembles)
        fit_total = sum(g["fit_s"] for g in ensembles)
        other = t["seconds"] - fit_wall
        per_build = sum(build_s) / len(build_s)
        train_total = per_step * p.ablation_train_steps
        builds_total = per_build * len(variants)
        total = raw_s + builds_total + train_total + other
        timed = raw_s + sum(build_s) + t["seconds"]
        sizes = ", ".join(str(g["members"]) for g in ensembles)
        seed_rate = members * steps / fit_wall
        how = (f"read raw lake {s(raw_s)}; {len(build_s)} variant datasets built ({per_build:.1f} s each) x "
               f"{len(variants)} = {s(builds_total)}; {steps} of {p.ablation_train_steps:,} steps of the {members} members "
               f"as {len(ensembles)} ensembles of {sizes} members (`recipe.variant_groups`, at most "
               f"{recipe.VARIANT_ENSEMBLE_MEMBERS}, at least one per worker) in {len(per_worker)} worker processes of "
               f"one torch thread (train_workers = {p.train_workers}; batch {params.get('batch_size')}): the workers' "
               f"fits took " + ", ".join(f"{v:.3f}" for v in worker_s_per_step.values()) + " s/step "
               f"({s(fit_total)} of fitting in {s(fit_wall)} of wall time, both workers busy {both:.0%} of it; "
               f"{seed_rate:.0f} seed-steps/s together) -> the busiest {per_step:.3f} s/step x "
               f"{p.ablation_train_steps:,} = {h(train_total)}; worker start, transfers and {len(variants)} "
               f"registrations {s(other)}; total {h(total)} (its SUMO episodes are in stage 5)"
               + (f"; not trained: {', '.join(reused[key])}, the champion's own training (`Registry.find_trained`)"
                  if reused[key] else "") + ".")
        c.rec.row(key, title, f"{steps} steps x {members} members in {len(per_worker)} workers + {len(build_s)} "
                              f"dataset builds", timed, total, how, b,
                  members=members, s_per_step=per_step, worker_s_per_step=list(worker_s_per_step.values()),
                  both_busy=both, ensembles=ensembles, build_s=build_s,
                  versions={k_: v["version"] for k_, v in cards.items()}, train_s=train_total)


# ----------------------------------------------------------------------------------- 7: report

def stage_report(c: Ctx) -> None:
    from models.registry import Registry
    from pipelines import experiments as X
    from pipelines import reports
    from pipelines.experiments.common import Inputs, finish, method_run
    from pipelines.experiments.e3_ablations import ABLATIONS
    from pipelines.experiments.e4_reward_weights import weight_grid
    from pipelines.methods import METHODS
    from warehouse.load import load_warehouse

    p, b = c.profile, {}
    if c.eval_result is None:
        raise RuntimeError("stage 7 needs stage 5's evaluation")
    res, D = c.eval_result, c.args.episode_s
    inputs = Inputs(c.root, p, c.ds, c.versions["crr"], {k: v for k, v in c.versions.items() if k != "crr"})
    run = {"mprs": [1.0], "volumes": ["medium"],
           "methods": {s_.method_name: method_run(s_.method, None) for s_ in c.eval_specs}}
    left_out = []
    try:
        with c.rec.timing(b, f"experiment tables: finish() on the {len(c.eval_specs)} stage-5 episodes") as tw:
            out = finish(inputs, "e1_methods", run, res)
    except Exception as e:  # noqa: BLE001 - a project error: recorded, then the episodes that validate
        c.rec.error("7_report_tables_all_episodes", e)
        res, left_out = _valid_episodes(res)
        b["timings"].pop(f"experiment tables: finish() on the {len(c.eval_specs)} stage-5 episodes", None)
        with c.rec.timing(b, f"experiment tables: finish() on {res.decisions.height} stage-5 episodes "
                             f"(left out, NaN in their episode rows: {', '.join(left_out)})") as tw:
            out = finish(inputs, "e1_methods", run, res)
    episodes_written = res.decisions.height
    with c.rec.timing(b, "E1 report section on them") as tr:
        X.BY_NAME["e1_methods"].report(out.path, c.root.reports / "e1_methods", None)
    cards = [Registry(c.root).card(v) for v in c.versions.values()]
    with c.rec.timing(b, f"training report ({len(cards)} cards, 2 epochs each)") as tt:
        reports.report_training(cards, c.root.reports / "training")
    with c.rec.timing(b, "warehouse load (all sources of this scratch root)") as th:
        load_warehouse(c.root, p.name, notes=[])
    n = episode_counts(p, len(weight_grid(p)), len(ABLATIONS), len(METHODS))
    written = sum(v for k, v in n.items() if k != "gate")
    factor = written * p.eval_duration_s / (episodes_written * D)
    tables = tw["seconds"] * factor
    report = tr["seconds"] * factor + tt["seconds"]
    wh = th["seconds"] * factor
    total = tables + report + wh
    timed = tw["seconds"] + tr["seconds"] + tt["seconds"] + th["seconds"]
    how = (f"on {episodes_written} stage-5 episodes of {D:g} s ({res.step_rows:,} step rows, "
           f"{res.vehicles.height:,} vehicle rows): tables {s(tw['seconds'])}, E1 section {s(tr['seconds'])}, "
           f"warehouse {s(th['seconds'])}, scaled by episode-seconds to E1-E5's {written} episodes of "
           f"{p.eval_duration_s:g} s (x {factor:.1f}; rows grow with simulated time): tables {s(tables)}, report "
           f"sections {s(tr['seconds'] * factor)} + training report {s(tt['seconds'])} (grows with epochs), "
           f"warehouse {s(wh)}; total {h(total)}. Rough: linear in rows, every section costed like E1's.")
    c.rec.row("7_report", "7. experiment tables + report + warehouse", "the stage-5 episodes as E1, its section, "
              "the warehouse", timed, total, how, b, factor=factor, step_rows=res.step_rows, left_out=left_out)


def _valid_episodes(res):
    """The evaluation without the episodes whose episode rows hold a NaN (which the schema refuses)."""
    import polars as pl

    floats = [k for k, t in res.episodes.schema.items() if t in (pl.Float64, pl.Float32)]
    bad = res.episodes.filter(pl.any_horizontal([pl.col(k).is_nan() for k in floats]))["eval_id"].unique().to_list()
    labels = res.decisions.filter(pl.col("eval_id").is_in(bad)).select(
        pl.format("{} (mpr {}, {})", "method", "mpr", "volume"))[:, 0].to_list()
    keep = lambda df: df.filter(~pl.col("eval_id").is_in(bad))  # noqa: E731
    return res.map(keep), labels


# ----------------------------------------------------------------------------------------- markdown

ORDER = ["1_data", "2_tuning", "3_train_crr", "3_train_bc", "3_train_bcq", "4_td3", "5_gate", "5_e1", "5_e2", "5_e3",
         "5_e4", "5_e5", "5_e6", "6_e3", "6_e4", "7_report"]


def write_markdown(data: dict, path: Path) -> None:
    rows = data["rows"]
    keys = [k for k in ORDER if k in rows] + [k for k in rows if k not in ORDER]
    total = sum(rows[k]["extrapolated_s"] for k in keys)
    loads = [t[f"load_{w}"]["loadavg_1_5_15"][0] for r in rows.values() for t in r["timings"].values()
             for w in ("start", "end")]
    lines = [
        "# `--profile paper` on this machine: time per stage",
        "",
        f"Measured {data.get('started_utc')} – {data.get('finished_utc')} by `docs/measurements/paper_profile.py` "
        f"({data.get('measurement_wall_s', 0) / 60:.0f} min of wall time), code version `{data.get('code_version')}`, "
        f"on {data['machine']['cpus']} CPUs ({data['machine'].get('cpu', 'CPU model not recorded')}"
        f"{_family_model(data['machine'])}, bf16 in "
        f"hardware: {data['machine'].get('native_bf16', 'not recorded')}), no GPU, torch {data['machine']['torch']} with "
        f"{data['machine']['torch_threads']} thread(s). The full arithmetic of each row is in `{path.with_suffix('.json').name}` "
        "(`rows.<key>.how`), with every timing's load average at its start and end.",
        "",
        f"**Machine load.** 1-minute load average {min(loads):.1f}–{max(loads):.1f} (median "
        f"{sorted(loads)[len(loads) // 2]:.1f}) at the timings' starts and ends, on 2 cores: mostly the "
        "measurement's own processes (its two SUMO evaluation workers, polars' threads). A figure taken beside "
        "other work is inflated by up to about load/2; see the episode timing's measured parallelism.",
        "",
        "| stage | what was timed | timed [s] | extrapolated [h] | how extrapolated |",
        "| --- | --- | ---: | ---: | --- |",
    ]
    for k in keys:
        r = rows[k]
        lines.append(f"| {r['stage']} | {r['what_was_timed']} | {r['timed_s']:,.1f} | {r['extrapolated_h']:,.2f} | "
                     f"{r['how'].replace('|', '/')} |")
    lines.append(f"| **end to end** | | {sum(rows[k]['timed_s'] for k in keys):,.1f} | **{total / H:,.1f}** | "
                 "sum of the rows (the main job runs its assets one after another) |")
    lines += ["", f"End to end: **{total / H:,.1f} h** against a 6-hour target "
              f"({'met' if total <= 6 * H else f'missed by {total / H - 6:,.1f} h, {total / (6 * H):.1f} x'})."]
    top = sorted(keys, key=lambda k: -rows[k]["extrapolated_s"])[:5]
    lines += ["", "Largest stages: " + "; ".join(f"{rows[k]['stage']} {rows[k]['extrapolated_h']:,.2f} h "
                                                  f"({100 * rows[k]['extrapolated_s'] / total:.0f} %)" for k in top) + "."]
    for again in data.get("remeasured", []):
        lines += ["", f"**Re-measured rows.** {', '.join(again['rows'])} at {again['started_utc']} – "
                  f"{again['finished_utc']}, code version `{again['code_version']}` (`{again['command']}`); the other "
                  "rows as first measured."]
    if "episode_timing" in data:
        lines += ["", "**Episode timing (stage 5).** " + data["episode_timing"]["how"] + "."]
    if data.get("errors"):
        lines += ["", "**Errors.**"] + [f"- `{k}`: {v['error']}" for k, v in data["errors"].items()]
    lines += ["", "Caveats: fractions were timed at the real ensemble sizes and batch sizes; the curve episodes' "
              "length depends on how the policy drives (an early policy that creeps runs the 240-step limit), so the "
              "evaluation rows hold for policies like the barely trained ones timed; the tuning row spends the rung "
              "reach of one whole study (Optuna's successive halving keeps more than 1/eta at each rung; its row says "
              "which study), and another dataset's study may prune more or less; the report/warehouse row is "
              "linear in rows and rough.", ""]
    path.write_text("\n".join(lines))


# --------------------------------------------------------------------------------------------- main

STAGES = {"1": stage_data, "2": stage_tuning, "3": stage_training, "4": stage_td3, "5": stage_episodes,
          "6": stage_variants, "7": stage_report}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None,
                    help="the JSON written (default: --into's file, else docs/measurements/paper_profile.json)")
    ap.add_argument("--md", type=Path, default=None, help="Markdown table (default: --out with .md)")
    ap.add_argument("--home", type=Path, default=Path("/tmp/ilsg_paper_measure"), help="scratch data root (emptied)")
    ap.add_argument("--reuse-home", action="store_true", help="keep --home and its dataset (skips stage 1 if absent)")
    ap.add_argument("--stages", default="1234567")
    ap.add_argument("--tune-steps", type=int, default=100, help="steps timed per tuning ensemble (of 2,000)")
    ap.add_argument("--tune-study", type=Path, default=None,
                    help="a whole paper-profile study (its journal, or a summary --save-tune-study wrote) whose "
                         "trials the tuning row prices (default: paper_study_zen5.json beside this script)")
    ap.add_argument("--save-tune-study", type=Path, default=None,
                    help="write the summary of the study the tuning row priced (its finished trials) here")
    ap.add_argument("--crr-steps", type=int, default=1000)
    ap.add_argument("--bc-steps", type=int, default=1000)
    ap.add_argument("--bcq-steps", type=int, default=300)
    ap.add_argument("--td3-steps", type=int, default=400, help="env steps per seed timed")
    ap.add_argument("--td3-start", type=int, default=100, help="random steps per seed in the timed run")
    ap.add_argument("--episode-s", type=float, default=900.0, help="simulated seconds of each timed episode")
    ap.add_argument("--decisions", type=int, default=1000)
    ap.add_argument("--e3-steps", type=int, default=100)
    ap.add_argument("--e4-steps", type=int, default=60)
    ap.add_argument("--e4-builds", type=int, default=2, help="E4 variant datasets actually built (the rest reuse them)")
    ap.add_argument("--keep", action="store_true", help="keep the scratch data root afterwards")
    ap.add_argument("--crr", default=None, metavar="VERSION",
                    help="a CRR registered in --home (with --reuse-home --keep) that stage 6 takes the champion's "
                         "hyperparameters from when stage 3 is not run")
    ap.add_argument("--into", type=Path, default=None,
                    help="an earlier run's JSON (this CPU's): the stages run now replace its rows, into --out")
    ap.add_argument("--override", action="append", default=[], metavar="FIELD=VALUE",
                    help="change a paper-profile field (only to try the script quickly; the output then says so)")
    args = ap.parse_args()
    args.out = args.out or args.into or Path("docs/measurements/paper_profile.json")

    if args.home.resolve() == (Path(__file__).resolve().parents[2] / ".ilsg").resolve():
        raise SystemExit("refusing to measure in the checkout's own data root")
    if args.home.exists() and not args.reuse_home:
        shutil.rmtree(args.home)
    os.environ["ILSG_HOME"] = str(args.home)  # anything that resolves the default root finds the scratch one
    os.environ.pop("ILSG_POSTGRES_URL", None)  # studies in the scratch root's journal files

    import torch

    from models import hardware
    from models.algorithm import TORCH_THREADS
    from pipelines.paths import DataRoot, code_version
    from pipelines.profiles import get_profile

    rec = Recorder(args.out)
    earlier = json.loads(args.into.read_text()) if args.into else None
    profile = get_profile("paper")
    for item in args.override:
        field, value = item.split("=", 1)
        kind = type(getattr(profile, field))
        profile = replace(profile, **{field: tuple(float(x) if kind is tuple and x[0].isdigit() else x
                                                   for x in value.split(",")) if kind is tuple else kind(value)})
    t_start = time.perf_counter()
    rec.data.update({"started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                     "command": " ".join([Path(sys.executable).name, *sys.argv]), "args": {k: str(v) for k, v in vars(args).items()},
                     "code_version": code_version(), "profile": profile.as_dict(), "home": str(args.home),
                     "machine": {**hardware.machine(), "platform": platform.platform(),
                                 "torch_threads": TORCH_THREADS, "cuda": torch.cuda.is_available(),
                                 "load_at_start": machine_load()}})
    if earlier is not None:  # rows measured now replace the earlier run's; the rest stay as measured then
        same = ("cpu", "cpu_family", "cpu_model_number", "cpus", "torch")
        if any(earlier["machine"].get(k) != rec.data["machine"].get(k) for k in same):
            raise SystemExit(f"{args.into} was measured on another machine "
                             f"({ {k: earlier['machine'].get(k) for k in same} }): measure it whole here")
        now = {k: rec.data[k] for k in ("started_utc", "command", "code_version")}
        rec.data = {**earlier, "errors": {}}
        rec.data.setdefault("remeasured", []).append(now)
    rec.save()
    c = Ctx(rec, DataRoot.resolve(args.home), profile, args, Meter())
    if args.crr:
        c.versions["crr"] = args.crr
    for key in args.stages:
        fn = STAGES[key]
        print(f"stage {key}: {fn.__name__} (load {os.getloadavg()[0]:.1f})", flush=True)
        try:
            if key != "1" and c.ds is None:
                load_dataset(c)
            fn(c)
        except Exception as e:  # noqa: BLE001 - record and go on
            rec.error(f"stage_{key}", e)
    finished = datetime.now(timezone.utc).isoformat(timespec="seconds")
    if earlier is None:
        rec.data["finished_utc"] = finished
        rec.data["measurement_wall_s"] = round(time.perf_counter() - t_start, 1)
        rec.data["machine"]["load_at_end"] = machine_load()
    else:
        rec.data["remeasured"][-1].update(finished_utc=finished, rows=rec.written,
                                          measurement_wall_s=round(time.perf_counter() - t_start, 1))
    rows = rec.data["rows"]
    rec.data["end_to_end_h"] = round(sum(r["extrapolated_s"] for r in rows.values()) / H, 2)
    rec.data["target_h"] = 6.0
    rec.save()
    write_markdown(rec.data, args.md or args.out.with_suffix(".md"))
    print(f"end to end: {rec.data['end_to_end_h']} h; wrote {args.out}", flush=True)
    if not args.keep:
        shutil.rmtree(args.home, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
