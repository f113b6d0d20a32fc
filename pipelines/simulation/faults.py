"""Observation faults at inference (paper §5.4.2 and §4.1's relaxed assumptions): what a
controller sees when V2V or V2I messages are lost, delayed or dropped, or sensors are noisy.

Own sensors give d and v; V2V gives the leader features (dd, dv, da); V2I gives SPaT
(t_cur, t_next, p_cur). Delay and packet loss act on the V2X features; noise on the sensed
distances and speeds (d, v, dd, dv).
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from pipelines import features as F

_IDX = {n: i for i, n in enumerate(F.STATE_NAMES)}
V2X = [_IDX[n] for n in (*F.LEADER_FEATURES, *F.SPAT_FEATURES)]
NOISY = [_IDX[n] for n in ("d", "v", "dd", "dv")]


@dataclass(frozen=True)
class FaultConfig:
    #: Leader features replaced by the no-leader defaults (dd 1000, dv 0, da 0).
    v2v_loss: bool = False
    #: SPaT replaced by its defaults (t_cur 0, t_next 0, p_cur 0).
    v2i_loss: bool = False
    #: V2X features arrive this many decision steps late.
    delay_steps: int = 0
    #: Probability that a vehicle's V2X message is lost at a step; the last one received is used.
    packet_loss: float = 0.0
    #: Standard deviation of Gaussian noise on d, v, dd, dv (m or m/s).
    noise_std: float = 0.0

    @property
    def name(self) -> str:
        parts = [k for k in ("v2v_loss", "v2i_loss") if getattr(self, k)]
        if self.delay_steps:
            parts.append(f"delay{self.delay_steps}")
        if self.packet_loss:
            parts.append(f"loss{self.packet_loss:g}")
        if self.noise_std:
            parts.append(f"noise{self.noise_std:g}")
        return "+".join(parts) or "none"

    def as_dict(self) -> dict:
        return asdict(self)


class FaultModel:
    """Applies a FaultConfig to batches of observations, vehicle by vehicle, over an episode."""

    def __init__(self, cfg: FaultConfig, seed: int = 0):
        if not 0.0 <= cfg.packet_loss <= 1.0:
            raise ValueError(f"packet_loss must be in [0, 1], got {cfg.packet_loss}")
        if cfg.delay_steps < 0 or cfg.noise_std < 0:
            raise ValueError("delay_steps and noise_std must not be negative")
        self.cfg = cfg
        self._noop = cfg == FaultConfig()  # decided once, not at every decision step
        self.rng = np.random.default_rng(seed)
        self._history: dict[str, deque] = {}
        self._held: dict[str, np.ndarray] = {}

    def apply(self, veh_ids: list[str], obs: np.ndarray) -> np.ndarray:
        c = self.cfg
        if self._noop:
            return obs
        out = np.array(obs, dtype=float, copy=True)
        for k, vid in enumerate(veh_ids):
            v2x = out[k, V2X].copy()
            if c.delay_steps:
                hist = self._history.setdefault(vid, deque(maxlen=c.delay_steps + 1))
                hist.append(v2x)
                v2x = hist[0]  # k steps old (the oldest there is at the start)
            if c.packet_loss:
                if vid in self._held and self.rng.random() < c.packet_loss:
                    v2x = self._held[vid]
                self._held[vid] = v2x
            out[k, V2X] = v2x
        if c.noise_std:
            out[:, NOISY] += self.rng.normal(0.0, c.noise_std, (len(veh_ids), len(NOISY)))
            out[:, _IDX["v"]] = np.maximum(out[:, _IDX["v"]], 0.0)
        if c.v2v_loss:
            for n, val in F.NO_LEADER.items():
                out[:, _IDX[n]] = val
        if c.v2i_loss:
            for n, val in F.NO_SPAT.items():
                out[:, _IDX[n]] = val
        return out

    def forget(self, veh_id: str) -> None:
        self._history.pop(veh_id, None)
        self._held.pop(veh_id, None)
