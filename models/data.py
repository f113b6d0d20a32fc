"""The MDP dataset as tensors on the training device, sampled there: no per-step Python work.
States are stored as the networks read them (`models.inputs.NetworkInput.encode`: guarded by the
training support, the leader gap encoded, standardised), so training and acting agree."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl
import torch

from models.inputs import NetworkInput
from pipelines import features as F


@dataclass
class TensorData:
    """Encoded states, raw actions (m/s²), rewards and terminal flags of N transitions."""

    s: torch.Tensor  # (N, D') encoded: `inputs.encode` of the raw state
    a: torch.Tensor  # (N, 1)
    r: torch.Tensor  # (N,), or (R, N): R rewards of the same transitions (members pick theirs)
    s2: torch.Tensor  # (N, D')
    terminal: torch.Tensor  # (N,) 1.0 where s' is terminal (no bootstrap); truncation bootstraps
    inputs: NetworkInput

    @property
    def n(self) -> int:
        return self.s.shape[0]

    @property
    def features(self) -> tuple[str, ...]:
        return self.inputs.features


def from_transitions(df: pl.DataFrame, inputs: NetworkInput, device: str | torch.device = "cpu",
                     reward: str = "r") -> TensorData:
    """Tensors from an MdpTransitions table; s and s' encoded as the networks read them."""
    features = list(inputs.features)

    def block(cols: list[str]) -> torch.Tensor:
        return torch.from_numpy(df.select(cols).to_numpy().astype(np.float32))

    s = inputs.encode(block(features))
    s2 = inputs.encode(block([f + F.NEXT_SUFFIX for f in features]))
    return TensorData(s=s.to(device), a=block(["a"]).to(device), r=block([reward])[:, 0].to(device),
                      s2=s2.to(device), terminal=block(["terminal"])[:, 0].to(device), inputs=inputs)


def with_rewards(data: TensorData, rewards: list[np.ndarray]) -> TensorData:
    """The same transitions under R rewards (data.r of shape (R, N)): the members of an ensemble
    that differ in their reward weights read one row each (`Sampler`'s `reward_rows`)."""
    r = torch.from_numpy(np.stack([np.asarray(x, dtype=np.float32) for x in rewards]))
    if r.shape[1] != data.n:
        raise ValueError(f"rewards for {r.shape[1]} transitions, the data has {data.n}")
    return TensorData(s=data.s, a=data.a, r=r.to(data.s.device), s2=data.s2, terminal=data.terminal,
                      inputs=data.inputs)


class Sampler:
    """Batches of indices, one independent stream per ensemble member (seeded like a lone run).

    Members may see the data through views of their own: `masks` (E, 1, D') zero the encoded
    columns a member does not read (an ablation), `reward_rows` (E,) pick each member's reward
    from an (R, N) data.r (a reward weighting)."""

    def __init__(self, n: int, seeds: list[int], batch_size: int, device: str | torch.device = "cpu",
                 masks: torch.Tensor | None = None, reward_rows: torch.Tensor | None = None):
        self.n, self.batch_size, self.device = n, batch_size, device
        self.generators = [torch.Generator(device="cpu").manual_seed(10_000 + s) for s in seeds]
        self.masks, self.reward_rows = masks, reward_rows

    def indices(self, steps: int = 1) -> torch.Tensor:
        """(E, steps·B): step k's batch in columns k·B … (k+1)·B − 1. `randint` draws element by
        element, so one call for `steps` batches gives what `steps` calls would."""
        idx = torch.stack([torch.randint(self.n, (steps * self.batch_size,), generator=g) for g in self.generators])
        return idx.to(self.device)

    def batches(self, data: TensorData, steps: int, chunk_rows: int = 1 << 18):
        """`steps` batches (s, a, r, s2, terminal) of shapes (E, B, ·), gathered on the device a
        chunk of steps at a time (about `chunk_rows` rows per chunk), handed out as views."""
        members, b = len(self.generators), self.batch_size
        chunk = max(1, chunk_rows // (members * b))
        done = 0
        while done < steps:
            k = min(chunk, steps - done)
            idx = self.indices(k)
            block = [t[idx] for t in (data.s, data.a)]
            block.append(data.r[self.reward_rows.unsqueeze(1), idx] if data.r.dim() == 2 else data.r[idx])
            block += [data.s2[idx], data.terminal[idx]]
            if self.masks is not None:
                block[0], block[3] = block[0] * self.masks, block[3] * self.masks
            for j in range(k):
                yield tuple(t[:, j * b:(j + 1) * b] for t in block)
            done += k


def network_input(ds) -> NetworkInput:
    """The encoding of a dataset's state features: its training split's support (the manifest's)
    and the encoded columns' mean and std on that split."""
    features = tuple(ds.manifest["state_features"])
    rows = ds.transitions.filter(pl.col("split") == "train")
    return NetworkInput.fit(features, rows.select(features).to_numpy(), ds.manifest.get("support"))


def training_split(ds, device: str | torch.device = "cpu") -> TensorData:
    """The dataset's training split as tensors, encoded with `network_input(ds)`."""
    rows = ds.transitions.filter(pl.col("split") == "train")
    return from_transitions(rows, network_input(ds), device=device)
