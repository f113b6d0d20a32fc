"""Peak memory of an evaluation: the asking process and each SUMO worker, sampled from /proc.

    ILSG_HOME=/tmp/ph .venv/bin/python docs/measurements/evaluation_memory.py --profile paper \\
        --methods policy:crr-v19,policy:crr-v20,... --seeds 2 [--out FILE.json]

Runs every method × seed on the profile's base scenario through `pipelines.evaluation.runs.evaluate`
(the experiments' own call, in the profile's worker processes) and prints, as JSON, the peak
resident memory of this process and of each worker, the peak of all of them together, this
process's memory after the episodes and after writing them as an experiment does (the summary and
every table, `write_evaluation`), and the tables' rows and sizes (the steps' on disk, in the spool).
README "Evaluation in SUMO" (memory of an evaluation) has its figures. With `PYTHONPATH` at a
checkout of an earlier commit it measures that code (the script itself from this one).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path


def _rss_mib(pid: int | str = "self") -> int:
    """A process's resident memory now (its peak, for this process: `pipelines.measure.peak_rss_mb`)."""
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) // 1024 for line in f if line.startswith("VmRSS"))


def _descendants(pid: int) -> set[int]:
    seen, todo = set(), [pid]
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo += [int(c) for c in f.read().split()]
        except OSError:
            pass
    return seen


class Sampler:
    """Every process of this tree's RSS every `period` s: each one's peak and the tree's."""

    def __init__(self, period: float = 0.5):
        self.period, self.peaks, self.total_peak, self._stop = period, {}, 0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            total = 0
            for pid in _descendants(os.getpid()):
                try:
                    rss = _rss_mib(pid)
                    with open(f"/proc/{pid}/cmdline") as f:
                        name = f.read().replace("\0", " ").strip()
                except (OSError, KeyError):
                    continue
                total += rss
                kind = "this process" if pid == os.getpid() else ("sumo" if "sumo" in name.split(" ")[0] else
                                                                  "worker" if "multiprocessing.spawn" in name else name[:40])
                self.peaks[pid] = (max(self.peaks.get(pid, (0, kind))[0], rss), kind)
            self.total_peak = max(self.total_peak, total)
            self._stop.wait(self.period)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--methods", required=True, help="comma-separated controllers (idm, policy:crr-v2, ...)")
    ap.add_argument("--seeds", type=int, default=1, help="episodes per method")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()

    import polars as pl

    from pipelines.measure import peak_rss_mb
    from pipelines.drops.dataset import read_dataset
    from pipelines.evaluation.runs import EpisodeSpec, base_scenario, evaluate, write_evaluation
    from pipelines.paths import DataRoot
    from pipelines.profiles import get_profile

    if not os.environ.get("ILSG_HOME"):
        ap.error("set ILSG_HOME to the data root that holds the dataset and the policies")
    root = DataRoot.resolve(os.environ["ILSG_HOME"])
    profile = get_profile(args.profile)
    zone = read_dataset(root).manifest["control_zone"]["start_m"]
    base = base_scenario(profile, zone)
    methods = [m for m in args.methods.split(",") if m]
    specs = [EpisodeSpec(m, replace(base, seed=s, variant=m), label=m.split(":")[-1]) for m in methods
             for s in range(args.seeds)]
    around = {}

    def mark(name: str) -> None:
        around[name] = {"rss": _rss_mib(), "peak": round(peak_rss_mb())}

    t0 = time.perf_counter()
    with Sampler() as sampler, tempfile.TemporaryDirectory(dir=root.cache) as written:
        result = evaluate(specs, root, workers=profile.eval_workers,
                          progress=lambda i, n: print(f"{i}/{n} episodes, {time.perf_counter() - t0:.0f} s", flush=True))
        mark("after_episodes")
        write_evaluation(Path(written), result)  # what `experiments.common.finish` does: the summary and every table
        mark("after_writing")
        time.sleep(1.0)
    if isinstance(result.steps, pl.DataFrame):  # the code before the spool (run with PYTHONPATH at a checkout of it)
        steps = {"rows": result.steps.height, "MiB": round(result.steps.estimated_size() / 2 ** 20, 1)}
    else:
        steps = {"rows": result.step_rows,
                 "MiB on disk": round(sum(f.stat().st_size for f in result.spool.path.iterdir()) / 2 ** 20, 1)}
    tables = {"steps": steps,
              **{k: {"rows": getattr(result, k).height, "MiB": round(getattr(result, k).estimated_size() / 2 ** 20, 1)}
                 for k in ("vehicles", "episodes", "collisions", "decisions")}}
    out = {"profile": profile.name, "episodes": len(specs), "methods": methods, "seeds": args.seeds,
           "episode_s": profile.eval_duration_s, "workers": profile.eval_workers,
           "seconds": round(time.perf_counter() - t0, 1), "tables": tables, "this_process_MiB": around,
           "peak_MiB": {"all together": sampler.total_peak, "this process": round(peak_rss_mb()),
                        **{f"{kind} {pid}": mib for pid, (mib, kind) in
                           sorted(sampler.peaks.items(), key=lambda x: -x[1][0]) if kind == "worker"}}}
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
