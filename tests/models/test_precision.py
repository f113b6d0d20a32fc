"""The precision a run trains in: bf16 only where the hardware has it, fp32 elsewhere, the
environment's override, and the card saying which."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from models import algorithm_class
from models.hardware import PRECISION_ENV, bf16_unit, default_precision, machine, native_bf16, precision_for


def test_the_default_follows_the_hardware(monkeypatch):
    monkeypatch.delenv(PRECISION_ENV, raising=False)
    assert default_precision() == ("bf16" if native_bf16("cpu") else "fp32")
    for flag, expected in ((True, "bf16"), (False, "fp32")):  # what a machine with (without) AMX would get
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda flag=flag: flag)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
        assert native_bf16("cpu") is flag and default_precision("cpu") == expected


def test_the_machine_record_names_the_bf16_unit_and_the_vector_width(monkeypatch):
    here = machine()
    assert here["bf16_unit"] == bf16_unit() and here["native_bf16"] is (here["bf16_unit"] is not None)
    assert here["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    # The vendor's family and model numbers, as /proc/cpuinfo gives them where it does (x86 Linux).
    info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    family = next((int(v) for k, _, v in (line.partition(":") for line in info.splitlines())
                   if k.strip() == "cpu family" and v.strip().isdigit()), None)
    assert here["cpu_family"] == family
    assert family is None or isinstance(here["cpu_model_number"], int)
    for amx, avx512, unit in ((True, True, "amx"), (False, True, "avx512_bf16"), (False, False, None)):
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda amx=amx: amx)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda avx512=avx512: avx512)
        assert machine()["bf16_unit"] == unit and native_bf16("cpu") is (unit is not None)


def test_the_environment_overrides_the_hardware_and_a_wrong_value_is_named(monkeypatch):
    for value in ("bf16", "fp32"):
        monkeypatch.setenv(PRECISION_ENV, value)
        assert default_precision() == value
    monkeypatch.setenv(PRECISION_ENV, "fp16")
    with pytest.raises(ValueError, match=r"ILSG_PRECISION='fp16'.*fp32, bf16"):
        default_precision()


def test_an_algorithm_without_bf16_trains_in_fp32_whatever_the_default(monkeypatch):
    class Fp32Only:
        precisions = ("fp32",)

    monkeypatch.setenv(PRECISION_ENV, "bf16")
    assert precision_for(Fp32Only) == "fp32"
    assert precision_for(algorithm_class("crr")) == "bf16"
    assert precision_for(algorithm_class("crr"), "fp32") == "fp32"  # asked for, it wins
