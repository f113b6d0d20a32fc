"""Learned policies: ensemble networks, the algorithms — CRR (the paper's), BC, BCQ and TD3
(its baselines, Table 3) — the offline training loop, online training in SUMO for TD3
(`models.online`), checkpoints, Optuna tuning and the model registry.
"""

from __future__ import annotations

from pathlib import Path

ALGORITHM_NAMES = ("crr", "bc", "bcq", "td3")


def algorithm_class(name: str):
    if name == "crr":
        from models.crr import CRR

        return CRR
    if name == "bc":
        from models.bc import BC

        return BC
    if name == "bcq":
        from models.bcq import BCQ

        return BCQ
    if name == "td3":
        from models.td3 import TD3

        return TD3
    raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(ALGORITHM_NAMES)}")


def load_checkpoint(path: Path, device: str = "cpu"):
    """Any algorithm's checkpoint, by the name it records (weights only)."""
    from models.algorithm import read_checkpoint

    payload = read_checkpoint(path, device)
    return algorithm_class(payload["algorithm"]).from_payload(payload, path, device)
