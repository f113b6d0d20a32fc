"""The controller interface and the controllers that need no optimisation."""

from __future__ import annotations

import numpy as np


class Controller:
    """Decides accelerations for a batch of controlled vehicles.

    `external`: the simulation commands these vehicles through the safety law; otherwise SUMO
    drives them itself (plain IDM, or IDM with SUMO's GLOSA device when `glosa`).
    """

    name = "controller"
    external = True
    glosa = False

    def reset(self, seed: int) -> None:
        """Called at the start of every episode."""

    def act(self, obs: np.ndarray, veh_ids: list[str]) -> np.ndarray:
        raise NotImplementedError

    def applied(self, veh_ids: list[str], accel: np.ndarray) -> None:
        """The accelerations the safety law let through this step (a controller with memory uses them)."""

    def out_of_support(self, obs: np.ndarray) -> np.ndarray:
        """(n,) True where an observation lies outside the states this controller was built for
        (a learned policy's training support); never for a controller that was not learned."""
        return np.zeros(len(obs), dtype=bool)


class IdmController(Controller):
    """No guidance: CAVs drive with SUMO's IDM (paper Table 2), like the human drivers."""

    name = "idm"
    external = False


class GlosaController(IdmController):
    """SUMO's GLOSA device on every CAV (min speed 5 m/s, max speed factor 1.1, paper Appendix B)."""

    name = "glosa"
    glosa = True


class ConstantController(Controller):
    """Always the same acceleration: the adversary of the safety tests (e.g. always +2.6 m/s²)."""

    def __init__(self, accel: float):
        self.accel = float(accel)
        self.name = f"constant:{accel:g}"

    def act(self, obs, veh_ids):
        return np.full(len(veh_ids), self.accel)
