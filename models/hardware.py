"""What this machine's hardware decides: the precision training runs in (bf16 only where the
device has it in hardware) and the facts a speed figure or a model card records about it."""

from __future__ import annotations

import ctypes
import functools
import os
import platform

import torch

#: Overrides `default_precision` for every run in this environment ("bf16" or "fp32"): to train
#: as another machine did (at this machine's cost), or to pin fp32 for comparisons.
PRECISION_ENV = "ILSG_PRECISION"
PRECISIONS = ("fp32", "bf16")


def resolve_device(device: str | torch.device) -> torch.device:
    """A config's device: "auto" is CUDA when present, else the CPU."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def native_bf16(device: str | torch.device = "cpu") -> bool:
    """Whether `device` multiplies bfloat16 in hardware: AMX or AVX512-BF16 on a CPU, a CUDA GPU
    that has bf16. Elsewhere oneDNN emulates bf16 and a step is many times slower than in fp32
    (measured: 5-seed CRR 2,105 vs 70 ms per step on an AVX2-only AMD EPYC; README "Learning")."""
    dev = resolve_device(device)
    if dev.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if dev.type != "cpu":
        return False
    return bf16_unit() is not None


def bf16_unit() -> str | None:
    """Which of the CPU's units multiplies bfloat16: "amx", "avx512_bf16", or None (emulated)."""
    for unit, probe in (("amx", "_is_amx_tile_supported"), ("avx512_bf16", "_is_avx512_bf16_supported")):
        found = getattr(torch.cpu, probe, None)
        if found is not None and found():
            return unit
    return None


def default_precision(device: str | torch.device = "cpu") -> str:
    """The precision the pipeline trains in where an algorithm has it: bf16 autocast where the
    device has it in hardware (`native_bf16`), checked against fp32 on the quick profile (README
    "Learning": the same gate metrics within their seed intervals, the same champion decision);
    fp32 elsewhere; `ILSG_PRECISION` overrides both. Every card records the precision it trained
    in. Library code constructing a model directly gets fp32 unless it asks."""
    forced = os.environ.get(PRECISION_ENV, "").strip()
    if forced:
        if forced not in PRECISIONS:
            raise ValueError(f"{PRECISION_ENV}={forced!r}: it must be one of {', '.join(PRECISIONS)}")
        return forced
    return "bf16" if native_bf16(device) else "fp32"


def precision_for(cls, precision: str | None = None, device: str | torch.device = "cpu") -> str:
    """`precision` (default `default_precision(device)`) where `cls` trains in it, else fp32."""
    wanted = precision or default_precision(device)
    return wanted if wanted in cls.precisions else "fp32"


#: glibc's mallopt parameters (malloc.h) and the values training sets (`reuse_freed_memory`).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: Allocations up to this come from the heap, not from fresh mmaps: every activation and gradient of
#: an update (the largest, a tuning generation's 64 critic members over a batch, about 17 MB), and
#: glibc's own ceiling for the setting.
MMAP_THRESHOLD = 32 << 20
#: Freed heap kept for the next step's tensors up to this, instead of handed back to the kernel.
TRIM_THRESHOLD = 256 << 20


@functools.cache
def reuse_freed_memory() -> bool:
    """Keep freed tensors' memory in the process for the next step, where glibc's malloc (adapting its
    thresholds to the frees it sees) hands part of each step's activations back to the kernel and
    faults them in again, zeroed, at the next (the figures before and after: README "Benchmarks").
    What PyTorch's CPU tuning guides get with jemalloc or tcmalloc, without another allocator to
    install. Returns whether it was set: not where the C library has no `mallopt` (not glibc) or the
    user set glibc's MALLOC_*_ variables."""
    if any(name in os.environ for name in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this process runs on
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def machine() -> dict:
    """What a speed figure was measured on or a card trained on: the CPU's model, its cores, whether
    it has bf16 in hardware (which decides the default precision and most of the figures) and in
    which unit, the vector width torch's kernels use, torch's threads. The unit and the width tell
    CPUs apart that share a model name ("AMD EPYC" is both an AVX2-only Zen 3 and a Zen 4 with
    AVX-512 BF16); the vendor's family and model numbers tell apart those the unit and width do not
    (a Zen 4 is family 25, a Zen 5 family 26: the same "AMD EPYC" and AVX-512 BF16, but twice the
    bf16 matmul rate, README "Benchmarks")."""
    unit = bf16_unit()
    family, number = _cpu_family_model()
    return {"cpu": _cpu_model(), "cpu_family": family, "cpu_model_number": number, "cpus": os.cpu_count(),
            "native_bf16": unit is not None, "bf16_unit": unit,
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "threads": torch.get_num_threads(), "torch": torch.__version__}


@functools.cache
def _cpuinfo() -> dict[str, str]:
    """The first processor's `name : value` fields of /proc/cpuinfo (Linux), read once; empty elsewhere."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break  # the end of the first processor's block
                key, sep, value = line.partition(":")
                if sep:
                    fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    return fields


def _cpu_family_model() -> tuple[int | None, int | None]:
    """The CPU's vendor family and model numbers (x86 /proc/cpuinfo), None where not given."""
    def number(name):
        value = _cpuinfo().get(name, "")
        return int(value) if value.isdigit() else None

    return number("cpu family"), number("model")


@functools.cache
def _cpu_model() -> str:
    """The CPU's model name (read once: every card records it)."""
    return _cpuinfo().get("model name") or platform.processor() or platform.machine()
