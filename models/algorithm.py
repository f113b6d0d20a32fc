"""What every algorithm shares: its config's common fields, the ensemble of seeds, the training
loop over tensors on the device, acting, and a weights-only checkpoint."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from models.data import Sampler, TensorData
from models.inputs import NetworkInput

#: Torch threads for the small networks here: one by default. Measured on this 2-core machine with
#: another process busy: BCQ 13 vs 0.7 and CRR 39 vs 1.0 gradient steps/s with one vs two
#: threads (OpenMP workers spin for a core they do not get); SUMO workers run beside training.
#: Set when the first model is built, not at import.
TORCH_THREADS = int(os.environ.get("ILSG_TORCH_THREADS", "1"))

#: Version of the checkpoint layout written by `save`; `load` reads it and the older ones below.
#: 2: the network input (`models.inputs.NetworkInput`: support, gap encoding, normalisation);
#: 1: features, mean and std only (loads unguarded, reading dd raw, as it was trained).
FORMAT_VERSION = 2
READABLE_FORMATS = (1, 2)


@dataclass(frozen=True)
class AlgorithmConfig:
    """Fields every algorithm has."""

    #: Seeds trained together, one ensemble member each (init, batches and noise all follow the seed).
    seeds: tuple[int, ...] = (0,)
    #: Transitions per gradient step and member (Table 3: 256).
    batch_size: int = 256
    #: Hidden layers of every network (paper §5.1: two of 256 units, ReLU).
    hidden: tuple[int, ...] = (256, 256)
    #: "cpu", "cuda" or "auto" (CUDA when present).
    device: str = "cpu"

    def __post_init__(self):
        if not self.seeds:
            raise ValueError("at least one seed is needed")
        if self.batch_size < 1:
            raise ValueError("batch_size must be positive")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict):
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; known: {sorted(known)}")
        data = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**data)


class Algorithm:
    name = "algorithm"
    config_class = AlgorithmConfig
    #: What `precision` may be for this algorithm; "bf16" where its update runs its network passes
    #: under `autocast()` (each pass its own context, so no pass sees weights cast before a step).
    precisions: tuple[str, ...] = ("fp32",)

    def __init__(self, config: AlgorithmConfig, inputs: NetworkInput, *, precision: str = "fp32"):
        """`inputs`: what the networks read (the state features, their training support, the
        encoding and normalisation; `models.inputs`). `precision` "bf16" trains with the network
        passes in bfloat16 (weights, Adam and losses stay float32): faster on CPUs with AMX, but
        not the fp32 maths; acting and checkpoints are the same either way."""
        if precision not in self.precisions:
            raise ValueError(f"{self.name} trains in {' or '.join(self.precisions)}, not {precision!r}")
        self.precision = precision
        if torch.get_num_threads() != TORCH_THREADS:
            torch.set_num_threads(TORCH_THREADS)
        self.config = config
        self.inputs = inputs
        self.features = inputs.features
        self.members = len(config.seeds)
        self.state_dim = inputs.dim  # what the networks read: the encoded state
        self.steps = 0
        dev = config.device
        self.device = torch.device("cuda" if dev == "auto" and torch.cuda.is_available() else
                                   ("cpu" if dev == "auto" else dev))
        self._noise = [torch.Generator().manual_seed(50_000 + s) for s in config.seeds]
        self._sampler: Sampler | None = None  # made by the first `fit`, kept so that batches go on
        self.build()
        for m in self.modules().values():
            m.to(self.device)

    # -- what each algorithm defines ----------------------------------------------------------
    def build(self) -> None:
        raise NotImplementedError

    def modules(self) -> dict[str, torch.nn.Module]:
        raise NotImplementedError

    def update(self, s, a, r, s2, terminal) -> dict[str, float]:
        raise NotImplementedError

    def deterministic(self, s: torch.Tensor) -> torch.Tensor:
        """(E, B, D) normalised states → (E, B, 1) actions in the bounds."""
        raise NotImplementedError

    # -- shared -------------------------------------------------------------------------------
    def twin_q(self, net: torch.nn.Module, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Both twins' Q(s, a) of a critic ensemble laid out as member 2e + j (twin j of seed e):
        (E, B, ·) → (E, 2, B); float() undoes a bf16 autocast and is a no-op in fp32."""
        x = torch.cat([s, a], dim=-1).repeat_interleave(2, dim=0)  # (2E, B, D+1)
        return net(x).float().squeeze(-1).view(self.members, 2, -1)

    @staticmethod
    @torch.no_grad()
    def polyak(pairs, tau: float) -> None:
        """Soft target updates: each (target, online) module pair moves a fraction `tau` towards the online one."""
        for target, net in pairs:
            for t, p in zip(target.parameters(), net.parameters()):
                t.lerp_(p, tau)

    def adam(self, params, lr: float) -> torch.optim.Adam:
        """Adam with torch's fused kernel (one pass over each parameter instead of one per
        elementwise op: CRR steps/s per seed +17 % on the 2-core CPU; same update rule)."""
        return torch.optim.Adam(params, lr=lr, fused=self.device.type in ("cpu", "cuda"))

    def autocast(self):
        """The context for a network pass: bfloat16 autocast under precision "bf16", else none."""
        if self.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def noise(self, shape: torch.Size) -> torch.Tensor:
        """Standard normal noise of shape (E, …), each member from its own seeded stream."""
        out = torch.empty(shape)
        for e, g in enumerate(self._noise):
            torch.randn(shape[1:], generator=g, out=out[e])
        return out.to(self.device)

    def fit(self, data: TensorData, steps: int, callback: Callable[[int, dict], None] | None = None,
            log_every: int = 100) -> list[dict]:
        """`steps` gradient steps for every member on batches drawn on the device. Each member's
        batch stream goes on across calls: fit(d, a) then fit(d, b) trains as fit(d, a + b)."""
        if data.inputs != self.inputs:
            raise ValueError(f"the data is encoded for {data.inputs.columns} with other statistics than the "
                             f"model's {self.inputs.columns}: build both from one NetworkInput")
        if self._sampler is None or self._sampler.n != data.n:
            self._sampler = Sampler(data.n, list(self.config.seeds), self.config.batch_size, self.device)
        history = []
        for s, a, r, s2, terminal in self._sampler.batches(data, steps):
            self.steps += 1
            logs = self.update(s, a, r, s2, terminal)
            if self.steps % log_every == 0 or self.steps == 1:
                history.append({"step": self.steps, **logs})
                if callback:
                    callback(self.steps, logs)
        return history

    @torch.no_grad()
    def act(self, states: np.ndarray, member: int | None = None) -> np.ndarray:
        """Deterministic actions (m/s²) for raw states (n, D) — clipped to the training support
        first (`models.inputs`); all members (E, n) or one (n,)."""
        x = torch.as_tensor(np.asarray(states, dtype=np.float32), device=self.device)
        x = self.inputs.encode(x).unsqueeze(0).expand(self.members, -1, -1)
        out = self.deterministic(x).squeeze(-1).cpu().numpy()
        return out if member is None else out[member]

    def out_of_support(self, states: np.ndarray) -> np.ndarray:
        """(n,) True for the raw states the guard clips: some feature outside its training range."""
        return self.inputs.out_of_support(states)

    def save(self, path: Path) -> Path:
        """Weights only, with the config and the network input (features, support, encoding,
        normalisation): loadable with weights_only=True."""
        state = {name: m.state_dict() for name, m in self.modules().items()}
        payload = {"format_version": FORMAT_VERSION, "algorithm": self.name,
                   "config": json.dumps(self.config.as_dict(), sort_keys=True), "features": list(self.features),
                   "inputs": self.inputs.to_json(), "steps": self.steps, "state": state}
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(payload, path)
        return path

    @classmethod
    def load(cls, path: Path, device: str = "cpu") -> "Algorithm":
        return cls.from_payload(read_checkpoint(path, device), path, device)

    @classmethod
    def from_payload(cls, payload: dict, path: Path, device: str = "cpu") -> "Algorithm":
        """A model from a checkpoint already read (`read_checkpoint`): the file is read once."""
        version = payload.get("format_version")
        if version not in READABLE_FORMATS:
            raise ValueError(f"{path}: checkpoint format {version} is not one of {READABLE_FORMATS}")
        if payload["algorithm"] != cls.name:
            raise ValueError(f"{path} holds a {payload['algorithm']} model, not {cls.name}")
        config = cls.config_class.from_dict({**json.loads(payload["config"]), "device": device})
        if version == 1:
            inputs = NetworkInput.unguarded(tuple(payload["features"]), payload["mean"].numpy(), payload["std"].numpy())
        else:
            inputs = NetworkInput.from_dict(json.loads(payload["inputs"]))
        algo = cls(config, inputs)
        for name, m in algo.modules().items():
            m.load_state_dict(payload["state"][name])
        algo.steps = int(payload["steps"])
        return algo


def read_checkpoint(path: Path, device: str = "cpu") -> dict:
    """A checkpoint's payload, weights only: never an arbitrary pickle."""
    return torch.load(path, map_location=device, weights_only=True)
