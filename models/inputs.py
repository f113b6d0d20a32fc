"""What a policy's networks read: the MDP state guarded by its training support, with the leader gap
made visible, standardised — one encoding for training and acting, recorded in the checkpoint.

1. **The guard.** Each raw feature is clipped to its training range [low, high] (the dataset
   manifest's `support`) before anything else: a network is never asked about a state its data
   never covered. `out_of_support` says which states needed the clip (the `ood_share` metric).
2. **The leader gap.** The MDP contract keeps dd = 1000 m without a leader (the paper's default).
   Standardised with the real gaps, that value dominates: on the quick dataset dd has mean 361 m
   and std 457 m, so the gaps that matter (median 13.5 m) are squeezed into 0.3 σ. The network
   reads instead dd clipped at `gap_clip_m` and a has-leader flag (1 with a leader, 0 without):
   the gaps keep their resolution, and "no leader" is a flag, not a distance.
3. **Standardisation** of the encoded columns with their training-split mean and std.

A checkpoint of format 1 (before this module) has no support and read dd as it is: it loads as
`unguarded`, so it acts as it always did.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np
import torch

from pipelines import features as F

#: The gap beyond which a leader no longer shapes a follower's decision (m): 100 m is 7 s at the
#: 14 m/s speed limit. Measured on the quick dataset (README "Learning"): the encoded dd's std is
#: 43 m instead of 457 m, so the gaps that matter are resolved 10.6 times finer; in E1 the same
#: CRR trained both ways drives the same (reached share, travel time, jerk, near-miss rate within
#: noise at the quick run's size).
GAP_CLIP_M = 100.0
#: The flag's column name among the encoded inputs.
HAS_LEADER = "has_leader"


@dataclass(frozen=True)
class NetworkInput:
    #: The raw state features the policy reads, in `features.STATE` order.
    features: tuple[str, ...]
    #: Their training support: each feature's min and max on the training split (None: unguarded).
    low: tuple[float, ...] | None
    high: tuple[float, ...] | None
    #: dd as the network reads it: clipped here, with a has-leader flag (None: dd as it is).
    gap_clip_m: float | None
    #: Mean and std of the encoded columns (`columns`) on the training split.
    mean: tuple[float, ...]
    std: tuple[float, ...]

    def __post_init__(self):
        if (self.low is None) != (self.high is None):
            raise ValueError("a support needs both its low and its high bounds")
        if self.low is not None and not (len(self.low) == len(self.high) == len(self.features)):
            raise ValueError(f"support bounds for {len(self.low)} features, the policy reads {len(self.features)}")
        if not len(self.mean) == len(self.std) == self.dim:
            raise ValueError(f"normalisation for {len(self.mean)} columns, the encoding has {self.dim}")

    @property
    def columns(self) -> tuple[str, ...]:
        """The encoded columns: the features, then the has-leader flag when dd is encoded."""
        return (*self.features, HAS_LEADER) if self._encodes_gap else self.features

    @property
    def dim(self) -> int:
        return len(self.columns)

    @property
    def _encodes_gap(self) -> bool:
        return self.gap_clip_m is not None and "dd" in self.features

    @property
    def support(self) -> dict[str, list[float]] | None:
        if self.low is None:
            return None
        return {f: [lo, hi] for f, lo, hi in zip(self.features, self.low, self.high)}

    # -- building -------------------------------------------------------------------------------
    @classmethod
    def fit(cls, features: tuple[str, ...], states: np.ndarray, support: dict[str, list[float]] | None,
            gap_clip_m: float | None = GAP_CLIP_M) -> "NetworkInput":
        """The encoding for raw training states (N, len(features)): support from `support` (the
        dataset manifest's; else the states' own range), mean and std of the encoded columns."""
        features = tuple(features)
        states = np.asarray(states, dtype=np.float64)
        if support is None:
            low, high = states.min(axis=0).tolist(), states.max(axis=0).tolist()
        else:
            missing = [f for f in features if f not in support]
            if missing:
                raise ValueError(f"the support has no bounds for feature(s) {missing}")
            low, high = [float(support[f][0]) for f in features], [float(support[f][1]) for f in features]
        probe = cls(features, tuple(low), tuple(high), gap_clip_m, (0.0,) * _dim(features, gap_clip_m),
                    (1.0,) * _dim(features, gap_clip_m))
        enc = probe._encode_np(states)
        std = enc.std(axis=0)
        return cls(features, tuple(low), tuple(high), gap_clip_m, tuple(enc.mean(axis=0).tolist()),
                   tuple(np.where(std > 1e-9, std, 1.0).tolist()))

    @classmethod
    def unguarded(cls, features: tuple[str, ...], mean, std) -> "NetworkInput":
        """States standardised as they are: no support, dd read raw (format-1 checkpoints, tests)."""
        return cls(tuple(features), None, None, None, tuple(float(x) for x in np.asarray(mean).ravel()),
                   tuple(float(x) for x in np.asarray(std).ravel()))

    def subset(self, features: tuple[str, ...]) -> "NetworkInput":
        """This encoding restricted to `features` (kept in this one's order): what a policy reading
        only those features reads, with the same support and statistics (an ablation's members)."""
        missing = [f for f in features if f not in self.features]
        if missing:
            raise ValueError(f"feature(s) {missing} are not among this encoding's {list(self.features)}")
        keep = tuple(f for f in self.features if f in features)
        fi = [self.features.index(f) for f in keep]
        sub = (*keep, HAS_LEADER) if self.gap_clip_m is not None and "dd" in keep else keep
        ci = [self.columns.index(c) for c in sub]

        def pick(values, rows):
            return None if values is None else tuple(values[i] for i in rows)

        return NetworkInput(keep, pick(self.low, fi), pick(self.high, fi), self.gap_clip_m, pick(self.mean, ci),
                            pick(self.std, ci))

    def rows_of(self, other: "NetworkInput") -> list[int]:
        """Where each of `other`'s encoded columns sits among this encoding's columns; `other` must
        be this encoding restricted to some of its features (`subset`), statistics included."""
        expected = self.subset(other.features)
        if (expected.low is None) != (other.low is None) or expected.gap_clip_m != other.gap_clip_m or not all(
                np.allclose(a, b, rtol=1e-9, atol=1e-12) for a, b in
                ((expected.mean, other.mean), (expected.std, other.std), (expected.low or (), other.low or ()),
                 (expected.high or (), other.high or ()))):
            raise ValueError(f"the encoding of {list(other.columns)} is not this encoding's restricted to them "
                             "(another support or other statistics: not built on the same rows)")
        return [self.columns.index(c) for c in other.columns]

    # -- using ----------------------------------------------------------------------------------
    def out_of_support(self, states: np.ndarray) -> np.ndarray:
        """(n,) True where any feature of a raw state (n, len(features)) lies outside its support."""
        states = np.asarray(states, dtype=np.float64)
        if self.low is None:
            return np.zeros(states.shape[0], dtype=bool)
        return ((states < np.asarray(self.low)) | (states > np.asarray(self.high))).any(axis=1)

    def _encode_np(self, states: np.ndarray) -> np.ndarray:
        x = states
        if self.low is not None:
            x = np.clip(x, self.low, self.high)
        if self._encodes_gap:
            i = self.features.index("dd")
            has = (x[:, i] < F.NO_LEADER["dd"]).astype(np.float64)
            x = x.copy()
            x[:, i] = np.minimum(x[:, i], self.gap_clip_m)
            x = np.concatenate([x, has[:, None]], axis=1)
        return x

    def encode(self, states: torch.Tensor) -> torch.Tensor:
        """Raw states (..., len(features)) → standardised network inputs (..., dim), on their device."""
        x = states
        if self.low is not None:
            x = torch.clamp(x, torch.as_tensor(self.low, dtype=x.dtype, device=x.device),
                            torch.as_tensor(self.high, dtype=x.dtype, device=x.device))
        if self._encodes_gap:
            i = self.features.index("dd")
            dd = x[..., i]
            has = (dd < F.NO_LEADER["dd"]).to(x.dtype)
            x = torch.cat([x[..., :i], dd.clamp(max=self.gap_clip_m).unsqueeze(-1), x[..., i + 1:],
                           has.unsqueeze(-1)], dim=-1)
        mean = torch.as_tensor(self.mean, dtype=x.dtype, device=x.device)
        std = torch.as_tensor(self.std, dtype=x.dtype, device=x.device)
        return (x - mean) / std

    # -- recording ------------------------------------------------------------------------------
    def as_dict(self) -> dict:
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "NetworkInput":
        def tup(v):
            return None if v is None else tuple(float(x) for x in v)

        return cls(tuple(d["features"]), tup(d["low"]), tup(d["high"]), d["gap_clip_m"], tup(d["mean"]), tup(d["std"]))


def _dim(features: tuple[str, ...], gap_clip_m: float | None) -> int:
    return len(features) + (1 if gap_clip_m is not None and "dd" in features else 0)
