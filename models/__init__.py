"""Learned policies: what the networks read (`inputs`), ensemble networks, the algorithms — CRR
(the paper's), BC, BCQ and TD3 (its baselines, Table 3) — the offline training loop and the online
one (`online`: TD3 in an environment it is handed), checkpoints, Optuna tuning and the model
registry. This package imports torch and the shared contracts (`pipelines.features` and the other
modules at the root of `pipelines`), never a stage: it starts no simulation — evaluation during
training is a callable passed in (`training.Evaluate`), the environment of online training too.
"""

from __future__ import annotations

from pathlib import Path

from pipelines.methods import LEARNED as ALGORITHM_NAMES  # the learned methods are the algorithms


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
