"""A learned policy as a controller: the checkpoint's own state features and one ensemble member.
The model guards itself: a state outside its training support is clipped into it before the
networks see it (`models.inputs`), and `out_of_support` tells the harness which states were.

Episode seed s is driven by member s mod E (unless a member is fixed), so the spread of results
over evaluation seeds covers the training seeds as well as the traffic."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipelines import features as F
from pipelines.simulation.controllers.base import Controller


class PolicyController(Controller):
    def __init__(self, checkpoint: Path, member: int | None = None):
        from models import load_checkpoint  # torch only when a policy is evaluated

        self.model = load_checkpoint(Path(checkpoint))
        self.fixed_member = member
        self.member = member or 0
        self.columns = [F.STATE_NAMES.index(f) for f in self.model.features]
        self.name = f"policy:{self.model.name}"

    def reset(self, seed: int) -> None:
        if self.fixed_member is None:
            self.member = seed % self.model.members

    def act(self, obs: np.ndarray, veh_ids: list[str]) -> np.ndarray:
        return self.model.act(obs[:, self.columns], member=self.member)

    def out_of_support(self, obs: np.ndarray) -> np.ndarray:
        return self.model.out_of_support(obs[:, self.columns])
