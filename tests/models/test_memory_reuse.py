"""Training keeps freed memory for the next step (`models.hardware.reuse_freed_memory`): once the
heap has grown to its size, a real 5-seed CRR step at the paper's sizes page-faults almost never,
where glibc's defaults fault its activations in again at every step. The figure is the median over
30 single steps after 20 warm-up steps: the heap may still grow once, late, by a few MB (a mean over
20 steps read 112 faults per step on CI's machine for one such growth, 0.1 without it), and a
growth is not what this checks. Each side runs in its own process (malloc's settings are the
process's), the faults counted by the kernel (ru_minflt)."""

from __future__ import annotations

import json
import platform
import subprocess
import sys

import pytest

SCRIPT = """
import json, resource, statistics, sys
import torch
import models.algorithm as algorithm
from models.crr import CRR, CRRConfig
from models.training_speed import bench_data, standardise, tensor_data

if sys.argv[1] == "off":
    algorithm.reuse_freed_memory = lambda: False
data = tensor_data(standardise(bench_data(5_000)))
model = CRR(CRRConfig(seeds=tuple(range(5)), hidden=(256, 256), batch_size=256), data.inputs, precision="fp32")
model.fit(data, int(sys.argv[2]), log_every=10 ** 9)
faults = []
for _ in range(int(sys.argv[3])):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    model.fit(data, 1, log_every=10 ** 9)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({"median_faults_per_step": statistics.median(faults)}))
"""


def _faults_per_step(mode: str, warmup: int = 20, steps: int = 30) -> float:
    out = subprocess.run([sys.executable, "-c", SCRIPT, mode, str(warmup), str(steps)], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])["median_faults_per_step"]


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_a_training_step_reuses_freed_memory_instead_of_faulting_it_in():
    on, off = _faults_per_step("on"), _faults_per_step("off")
    assert on < 10, f"median {on} page faults per step with freed memory kept"
    assert off > 100 * max(on, 1), f"median {off} faults per step on glibc's defaults"  # 1,900 on a Zen 4 EPYC


def test_it_is_set_once_and_leaves_a_users_own_malloc_settings(monkeypatch):
    from models import hardware

    hardware.reuse_freed_memory.cache_clear()
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1000000")
    assert hardware.reuse_freed_memory() is False
    hardware.reuse_freed_memory.cache_clear()
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_")
    assert hardware.reuse_freed_memory() is (platform.libc_ver()[0] == "glibc")
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1000000")  # once set, later calls do not set it again
    assert hardware.reuse_freed_memory() is (platform.libc_ver()[0] == "glibc")
