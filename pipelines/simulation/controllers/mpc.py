"""Model predictive control, the paper's Appendix A, as a quadratic programme per decision.

Over a horizon of N steps of Δt = 0.5 s, decision variables are the accelerations a_0..a_{N−1}
(plus one slack per step); position x and speed v follow the double integrator. Costs (A1–A3,
weights 1 as in the paper):
- jerk: q2·Σ((a_k − a_{k−1}) / Δt)², a_{−1} the acceleration applied last step;
- distance: −q3·(x_N − x_0);
- safety: A2's −q1·TTC is not quadratic; its QP surrogate penalises q1·w_safe·Σ s_k² where
  s_k ≥ s0 + T·v_{k+1} − gap_{k+1} ≥ … is the shortfall below the IDM's desired gap to the
  leader (predicted at constant speed): it grows exactly where TTC falls;
- terminal (A3): p1·(x_N − x̂)² + p2·(v_N − v̂)² + p3·a_{N−1}², with x̂ the stop line and
  v̂ = 14 m/s at t_f, the earliest feasible green passage (A4, A5): t_f = max(t'_f, t_g), t'_f
  the minimum travel time at full acceleration (2.6 m/s²), t_g the green onset that t'_f
  falls in or the next one. When t_f lies beyond the horizon the targets are those of a
  constant-speed glide that reaches the stop line at t_f.
Bounds: −4.5 ≤ a ≤ 2.6, 0 ≤ v ≤ 14; before green the plan may not pass the stop line.
Solved with CasADi's qpOASES; every solve is timed.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from pipelines import features as F
from pipelines.simulation.controllers.base import Controller
from pipelines.simulation.scenario import IDM_PARAMS

_I = {n: i for i, n in enumerate(F.STATE_NAMES)}


@dataclass(frozen=True)
class MpcConfig:
    """Weights (paper: all 1) and horizon of the MPC."""

    q1: float = 1.0  # safety
    q2: float = 1.0  # jerk
    q3: float = 1.0  # distance
    p1: float = 1.0  # terminal position
    p2: float = 1.0  # terminal speed
    p3: float = 1.0  # terminal acceleration
    #: Scale of the gap-shortfall penalty relative to q1, so that safety dominates distance.
    w_safe: float = 10.0
    dt: float = F.STEP_S
    horizon_min: int = 4
    horizon_max: int = 30
    v_max: float = IDM_PARAMS["maxSpeed"]
    #: Durations of yellow and red of the study group (s): the next green after this one.
    yellow_s: float = 4.0
    red_s: float = 55.0


def terminal_time(d: float, v: float, t_cur: float, t_next: float, green: bool, cfg: MpcConfig) -> float:
    """t_f = max(t'_f, t_g) (A4, A5)."""
    a, vmax = F.ACTION_HIGH, cfg.v_max
    t_acc = max(0.0, (vmax - v) / a)
    d_acc = v * t_acc + 0.5 * a * t_acc**2
    if d_acc >= d:
        t_min = (-v + math.sqrt(v * v + 2 * a * max(d, 0.0))) / a
    else:
        t_min = t_acc + (d - d_acc) / vmax
    if green:
        t_g = 0.0 if t_min <= t_cur else t_cur + cfg.yellow_s + cfg.red_s
    else:
        t_g = t_next
    return max(t_min, t_g)


@contextlib.contextmanager
def _quiet_stdout():
    """qpOASES prints its licence banner from C++ on first use; keep it off the user's terminal."""
    # CasADi routes C++ output through Python's sys.stdout; a plain C library would write to fd 1.
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


class _Qp:
    """The QP's constant matrices for one horizon length, and its CasADi solver."""

    def __init__(self, n: int, cfg: MpcConfig):
        dt = cfg.dt
        self.n = n
        # v_{k} = v0 + Lv[k] @ a, x_{k} = k·dt·v0 + Lx[k] @ a, k = 0..n
        self.Lv = np.zeros((n + 1, n))
        self.Lx = np.zeros((n + 1, n))
        for k in range(1, n + 1):
            self.Lv[k, :k] = dt
            for j in range(k):
                self.Lx[k, j] = (k - j - 1) * dt * dt + 0.5 * dt * dt
        D = np.eye(n) - np.eye(n, k=-1)  # a_k − a_{k−1}
        H = np.zeros((2 * n, 2 * n))
        H[:n, :n] += 2 * cfg.q2 * (D.T @ D) / dt**2
        H[:n, :n] += 2 * cfg.p1 * np.outer(self.Lx[n], self.Lx[n])
        H[:n, :n] += 2 * cfg.p2 * np.outer(self.Lv[n], self.Lv[n])
        H[n - 1, n - 1] += 2 * cfg.p3
        H[n:, n:] = 2 * cfg.q1 * cfg.w_safe * np.eye(n)
        self.H = H
        self.D = D
        # Constraints: safety rows (n), speed rows (n), stop-line rows (n).
        T = IDM_PARAMS["tau"]
        A = np.zeros((3 * n, 2 * n))
        A[:n, :n] = -(T * self.Lv[1:] + self.Lx[1:])
        A[:n, n:] = np.eye(n)
        A[n:2 * n, :n] = self.Lv[1:]
        A[2 * n:, :n] = self.Lx[1:]
        self.A = A
        # The constant inputs as CasADi matrices once: converting the dense H and A from numpy at
        # every call cost more than qpOASES's solve itself (issue #14: 1.2 ms of a 1.5 ms decision).
        self.H_dm, self.A_dm = ca.DM(H), ca.DM(A)
        inf = 1e20
        self.lbx = ca.DM(np.concatenate([np.full(n, F.ACTION_LOW), np.zeros(n)]))
        self.ubx = ca.DM(np.concatenate([np.full(n, F.ACTION_HIGH), np.full(n, inf)]))
        self.first = True
        with _quiet_stdout():
            self.solver = ca.conic("mpc", "qpoases", {"h": ca.DM(H).sparsity(), "a": ca.DM(A).sparsity()},
                                   {"printLevel": "none", "error_on_fail": False})


class MpcController(Controller):
    name = "mpc"

    def __init__(self, cfg: MpcConfig = MpcConfig()):
        self.cfg = cfg
        self._qps: dict[int, _Qp] = {}
        self._last_a: dict[str, float] = {}
        self.solve_times: list[float] = []

    def reset(self, seed: int) -> None:
        self._last_a.clear()
        self.solve_times.clear()

    def _qp(self, n: int) -> _Qp:
        if n not in self._qps:
            self._qps[n] = _Qp(n, self.cfg)
        return self._qps[n]

    def plan(self, s: np.ndarray, a_prev: float = 0.0) -> np.ndarray:
        """The planned accelerations for one observation (the first is applied)."""
        c = self.cfg
        d, v = float(s[_I["d"]]), float(s[_I["v"]])
        green = s[_I["p_cur"]] == 1.0
        t_f = terminal_time(d, v, float(s[_I["t_cur"]]), float(s[_I["t_next"]]), green, c)
        n = int(np.clip(math.ceil(t_f / c.dt), c.horizon_min, c.horizon_max))
        q = self._qp(n)
        horizon = n * c.dt
        if t_f > horizon:  # glide: reach the stop line at t_f at constant speed
            x_hat, v_hat = d * horizon / t_f, min(d / t_f, c.v_max)
        else:
            x_hat, v_hat = d, c.v_max
        x0 = np.arange(n + 1) * c.dt * v  # positions with a = 0
        # Linear cost terms.
        g = np.zeros(2 * n)
        e0 = np.zeros(n)
        e0[0] = a_prev
        g[:n] += -2 * c.q2 * (q.D.T @ e0) / c.dt**2
        g[:n] += -c.q3 * q.Lx[n]
        g[:n] += 2 * c.p1 * (x0[n] - x_hat) * q.Lx[n]
        g[:n] += 2 * c.p2 * (v - v_hat) * q.Lv[n]
        inf = 1e20
        lba = np.full(3 * n, -inf)
        uba = np.full(3 * n, inf)
        dd, dv = float(s[_I["dd"]]), float(s[_I["dv"]])
        if dd < F.NO_LEADER["dd"]:
            k = np.arange(1, n + 1)
            v_lead = max(v + dv, 0.0)
            lba[:n] = IDM_PARAMS["minGap"] - dd - v_lead * k * c.dt + IDM_PARAMS["tau"] * v + x0[1:]
        lba[n:2 * n] = -v
        uba[n:2 * n] = c.v_max - v
        if not green:
            t_green = float(s[_I["t_next"]])
            before = np.arange(1, n + 1) * c.dt < t_green
            room = max(d, v * v / (2 * IDM_PARAMS["decel"]))  # already unable to stop: no constraint to violate
            uba[2 * n:][before] = room - x0[1:][before]
        with _quiet_stdout() if q.first else contextlib.nullcontext():  # the banner comes with the first solve
            sol = q.solver(h=q.H_dm, g=g, a=q.A_dm, lba=lba, uba=uba, lbx=q.lbx, ubx=q.ubx)
        q.first = False
        return np.asarray(sol["x"]).ravel()[:n]

    def act(self, obs: np.ndarray, veh_ids: list[str]) -> np.ndarray:
        out = np.empty(len(veh_ids))
        for k, vid in enumerate(veh_ids):
            t0 = time.perf_counter()
            a = float(self.plan(obs[k], self._last_a.get(vid, 0.0))[0])
            self.solve_times.append(time.perf_counter() - t0)
            out[k] = float(np.clip(a, F.ACTION_LOW, F.ACTION_HIGH))
            self._last_a[vid] = out[k]  # until the simulation reports what was applied
        return out

    def applied(self, veh_ids: list[str], accel: np.ndarray) -> None:
        """The jerk term's a_{−1} is the acceleration the vehicle got, not the one proposed."""
        for vid, a in zip(veh_ids, accel):
            self._last_a[vid] = float(a)
