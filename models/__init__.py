"""Learned policies: ensemble networks, CRR and BC, the training loop, checkpoints.

BCQ, TD3, Optuna tuning and the model registry come next (issue 5).
"""

from __future__ import annotations

from pathlib import Path

ALGORITHM_NAMES = ("crr", "bc")


def algorithm_class(name: str):
    if name == "crr":
        from models.crr import CRR

        return CRR
    if name == "bc":
        from models.bc import BC

        return BC
    raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(ALGORITHM_NAMES)}")


def load_checkpoint(path: Path, device: str = "cpu"):
    """Any algorithm's checkpoint, by the name it records (weights only)."""
    import torch

    payload = torch.load(path, map_location=device, weights_only=True)
    return algorithm_class(payload["algorithm"]).load(path, device=device)
