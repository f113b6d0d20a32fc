"""A learned policy as a controller: the checkpoint's own state features, its first ensemble member."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipelines import features as F
from pipelines.controllers.base import Controller


class PolicyController(Controller):
    def __init__(self, checkpoint: Path, member: int = 0):
        from models import load_checkpoint  # torch only when a policy is evaluated

        self.model = load_checkpoint(Path(checkpoint))
        self.member = member
        self.columns = [F.STATE_NAMES.index(f) for f in self.model.features]
        self.name = f"policy:{self.model.name}"

    def act(self, obs: np.ndarray, veh_ids: list[str]) -> np.ndarray:
        return self.model.act(obs[:, self.columns], member=self.member)
