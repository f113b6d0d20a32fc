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
from models.hardware import resolve_device, reuse_freed_memory
from models.inputs import NetworkInput
from models.optim import MemberAdam

#: Torch threads for the small networks here: one by default. Measured on this 2-core machine with
#: another process busy: BCQ 13 vs 0.7 and CRR 39 vs 1.0 gradient steps/s with one vs two
#: threads (OpenMP workers spin for a core they do not get); SUMO workers run beside training.
#: Set when the first model is built, not at import.
TORCH_THREADS = int(os.environ.get("ILSG_TORCH_THREADS", "1"))


def training_machine() -> dict:
    """`models.hardware.machine()` as a training runs on it: with the torch threads every model
    trains with (TORCH_THREADS, set when one is built), not those of the process asking. A fresh
    process (a Dagster step under the multiprocess executor, a model registered from a worker's
    result) has the cores' count until it builds a model, so a card written or looked up there
    would otherwise name threads no training ran with, and `Registry.find_trained` would miss."""
    from models.hardware import machine

    return {**machine(), "threads": TORCH_THREADS}


#: Version of the checkpoint layout written by `save`; `load` reads it and the older ones below.
#: 2: the network input (`models.inputs.NetworkInput`: support, gap encoding, normalisation);
#: 1: features, mean and std only (loads unguarded, reading dd raw, as it was trained).
FORMAT_VERSION = 2
#: The key under which an update may return its losses per member ((E,) tensors), kept in
#: `Algorithm.member_history` at the logged steps: what each variant of an ensemble records.
MEMBER_LOSSES = "_member_losses"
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
    #: Config fields each ensemble member may set for itself (`member_params`): the trials of a
    #: study as one ensemble, each with its own learning rates and return settings.
    per_member: tuple[str, ...] = ()
    #: Whether members may read views of their own (`member_inputs`, `member_rewards`): the
    #: variants of an ablation or a reward grid as one ensemble.
    member_views: bool = False

    def __init__(self, config: AlgorithmConfig, inputs: NetworkInput, *, precision: str = "fp32",
                 member_params: tuple[dict, ...] | None = None,
                 member_inputs: tuple[NetworkInput, ...] | None = None,
                 member_rewards: tuple[int, ...] | None = None):
        """`inputs`: what the networks read (the state features, their training support, the
        encoding and normalisation; `models.inputs`). `precision` "bf16" trains with the network
        passes in bfloat16 (weights, Adam and losses stay float32): faster on CPUs with AMX, but
        not the fp32 maths; acting and checkpoints are the same either way. `member_params`: one
        dict per member (config.seeds) of `per_member` fields that member sets for itself over the
        config's value — it then trains exactly as a lone run with those settings and its seed
        given the same `member_params` would (Adam with a rate per member, `models.optim`).
        `member_inputs`: one encoding per member, each `inputs` restricted to some features
        (`NetworkInput.subset`): the member reads only those (its other inputs held at zero, their
        weights zero), exactly as a lone run on those features would. `member_rewards`: one row per
        member of the (R, N) rewards `fit` is then given (`models.data.with_rewards`)."""
        if precision not in self.precisions:
            raise ValueError(f"{self.name} trains in {' or '.join(self.precisions)}, not {precision!r}")
        if member_params is not None:
            if len(member_params) != len(config.seeds):
                raise ValueError(f"{len(member_params)} member settings for {len(config.seeds)} seeds")
            unknown = sorted({k for p in member_params for k in p} - set(self.per_member))
            if unknown:
                raise ValueError(f"{self.name} members cannot set {unknown} for themselves; they can set "
                                 f"{list(self.per_member)}")
            member_params = tuple(dict(p) for p in member_params)
        self.member_params = member_params
        if (member_inputs is not None or member_rewards is not None) and not self.member_views:
            raise ValueError(f"{self.name} members cannot read views of their own (member_inputs, member_rewards)")
        for name, given in (("member_inputs", member_inputs), ("member_rewards", member_rewards)):
            if given is not None and len(given) != len(config.seeds):
                raise ValueError(f"{len(given)} {name} for {len(config.seeds)} seeds")
        self.member_inputs = None if member_inputs is None else tuple(member_inputs)
        self._rows = None if member_inputs is None else [inputs.rows_of(m) for m in member_inputs]
        self._masks = None
        if self._rows is not None:
            self._masks = torch.zeros(len(self._rows), 1, inputs.dim)
            for e, rows in enumerate(self._rows):
                self._masks[e, 0, rows] = 1.0
        self.member_rewards = None if member_rewards is None else tuple(int(k) for k in member_rewards)
        self.precision = precision
        if torch.get_num_threads() != TORCH_THREADS:
            torch.set_num_threads(TORCH_THREADS)
        reuse_freed_memory()
        self.config = config
        self.inputs = inputs
        self.features = inputs.features
        self.members = len(config.seeds)
        self.state_dim = inputs.dim  # what the networks read: the encoded state
        self.steps = 0
        self.device = resolve_device(config.device)
        self._noise = [torch.Generator().manual_seed(50_000 + s) for s in config.seeds]
        self._sampler: Sampler | None = None  # made by the first `fit`, kept so that batches go on
        #: Per logged step, each member's losses (where the update gives them, `MEMBER_LOSSES`).
        self.member_history: list[dict] = []
        if self._masks is not None:
            self._masks = self._masks.to(self.device)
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

    def input_rows(self, e: int, extra: int = 0) -> list[int] | None:
        """The first-layer inputs member e reads: its state columns, then `extra` inputs after the
        state (a critic's action); None when every member reads everything."""
        if self._rows is None:
            return None
        return [*self._rows[e], *range(self.state_dim, self.state_dim + extra)]

    def member_value(self, field: str) -> torch.Tensor:
        """(E,) each member's value of a config field: its own (`member_params`) or the config's."""
        default = float(getattr(self.config, field))
        values = [p.get(field, default) for p in self.member_params] if self.member_params else [default] * self.members
        return torch.tensor(values, dtype=torch.float32, device=self.device)

    def adam(self, params, lr_field: str):
        """Adam on `params` at the config's `lr_field`: torch's fused kernel (one pass over each
        parameter instead of one per elementwise op: CRR steps/s per seed +17 % on the 2-core CPU),
        or, when members set their own rates, Adam with a rate per member (`models.optim`)."""
        if self.member_params is not None:
            return MemberAdam(params, self.member_value(lr_field))
        return torch.optim.Adam(params, lr=getattr(self.config, lr_field), fused=self.device.type in ("cpu", "cuda"))

    def optimizers(self) -> dict[str, object]:
        """The algorithm's optimizers by attribute name (those `keep_members` carries over)."""
        return {k: v for k, v in vars(self).items() if isinstance(v, (MemberAdam, torch.optim.Optimizer))}

    def keep_members(self, keep: list[int]) -> None:
        """Reduce the ensemble to members `keep` (pruned trials leave the program): their weights,
        optimizer moments, noise and batch streams go on exactly as if the others had never been
        there. Only for ensembles whose members set their own settings (`member_params`)."""
        if self.member_params is None:
            raise ValueError("only an ensemble built with member_params can drop members")
        old = self.members
        sliced = {}
        for name, module in self.modules().items():
            per = module.members // old
            rows = torch.tensor([per * e + j for e in keep for j in range(per)])
            module.select_members(rows)
            sliced[id(module)] = module
        opt_modules = self._optimized_modules()
        for attr, opt in self.optimizers().items():
            setattr(self, attr, opt.reduced([p for m in opt_modules[attr] for p in m.parameters()], keep))
        self._noise = [self._noise[e] for e in keep]
        if self.member_inputs is not None:
            self.member_inputs = tuple(self.member_inputs[e] for e in keep)
            self._rows, self._masks = [self._rows[e] for e in keep], self._masks[keep]
        if self.member_rewards is not None:
            self.member_rewards = tuple(self.member_rewards[e] for e in keep)
        if self._sampler is not None:
            self._sampler.generators = [self._sampler.generators[e] for e in keep]
            self._sampler.masks, self._sampler.reward_rows = self._masks, self._reward_rows()
        self.config = dataclasses.replace(self.config, seeds=tuple(self.config.seeds[e] for e in keep))
        self.member_params = tuple(self.member_params[e] for e in keep)
        self.member_history = [{k: (v if k == "step" else [v[e] for e in keep]) for k, v in h.items()}
                               for h in self.member_history]
        self.members = len(keep)
        self._keep_extra(keep)

    def _reward_rows(self) -> torch.Tensor | None:
        return None if self.member_rewards is None else torch.tensor(self.member_rewards, device=self.device)

    def member_model(self, rows: list[int]) -> "Algorithm":
        """Members `rows` as a model of their own — what registering one variant of an ensemble
        keeps: those members' weights (their own inputs only), their config (their own settings
        folded in) and their encoding; acting as they act here. The members must share their
        settings and their encoding."""
        rows = list(rows)
        params = [self.member_params[e] for e in rows] if self.member_params else [{}]
        encodings = [self.member_inputs[e] for e in rows] if self.member_inputs else [self.inputs]
        if any(p != params[0] for p in params) or any(i != encodings[0] for i in encodings):
            raise ValueError(f"members {rows} differ in their settings or encodings: not one model")
        config = dataclasses.replace(self.config, seeds=tuple(self.config.seeds[e] for e in rows), **params[0])
        lone = type(self)(config, encodings[0], precision=self.precision)
        in_rows = self._rows[rows[0]] if self._rows else list(range(self.state_dim))
        for name, module in self.modules().items():
            per = module.members // self.members
            take = torch.tensor([per * e + j for e in rows for j in range(per)])
            target = lone.modules()[name]
            with torch.no_grad():
                for i, (src, dst) in enumerate(zip(module.layers, target.layers)):
                    w = src.weight[take]
                    if i == 0:  # the state columns the members read, then what follows the state
                        w = w[:, [*in_rows, *range(self.state_dim, w.shape[1])]]
                    dst.weight.copy_(w)
                    dst.bias.copy_(src.bias[take])
        lone.steps = self.steps
        lone.member_history = [{k: (v if k == "step" else [v[e] for e in rows]) for k, v in h.items()}
                               for h in self.member_history]
        return lone

    @classmethod
    def join_members(cls, parts: list["Algorithm"]) -> "Algorithm":
        """Ensembles trained apart (the same config and encoding but their seeds) as one, members in
        the parts' order: `member_model`'s inverse, what a training split over processes gives back.
        A member trains the same in whatever ensemble it is, so the joined model is the one the
        seeds would have made together (tests/learning/test_ensemble_pool.py)."""
        first = parts[0]
        if any(type(p) is not cls for p in parts):
            raise ValueError(f"only {cls.name} ensembles join into a {cls.name} ensemble")
        for p in parts:
            if (dataclasses.replace(p.config, seeds=first.config.seeds) != first.config or p.inputs != first.inputs
                    or (p.precision, p.steps) != (first.precision, first.steps)
                    or (p.member_params, p.member_inputs, p.member_rewards) != (None, None, None)):
                raise ValueError("ensembles join only when they differ in their seeds alone")
        seeds = tuple(s for p in parts for s in p.config.seeds)
        joined = cls(dataclasses.replace(first.config, seeds=seeds), first.inputs, precision=first.precision)
        for name, module in joined.modules().items():
            states = [p.modules()[name].state_dict() for p in parts]
            module.load_state_dict({k: torch.cat([st[k] for st in states]) for k in states[0]})
        joined.steps = first.steps
        joined.member_history = [{k: (v if k == "step" else [x for h in hs for x in h[k]]) for k, v in hs[0].items()}
                                 for hs in zip(*(p.member_history for p in parts))]
        return joined

    def history_of_members(self) -> list[dict]:
        """`member_history` as a run's history: each logged step's losses averaged over the members."""
        return [{k: (v if k == "step" else sum(v) / len(v)) for k, v in h.items()} for h in self.member_history]

    def _optimized_modules(self) -> dict[str, list[torch.nn.Module]]:
        """Optimizer attribute → the modules whose parameters it steps (in order); each algorithm
        that can drop members says it."""
        raise NotImplementedError(f"{self.name} does not drop members")

    def _keep_extra(self, keep: list[int]) -> None:
        """Per-member state beyond modules, optimizers and streams (none by default)."""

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
        if (data.r.dim() == 2) != (self.member_rewards is not None):
            raise ValueError("rewards per member need data with several rewards (models.data.with_rewards) and "
                             "member_rewards saying which is whose; one reward needs neither")
        if self.member_rewards is not None and max(self.member_rewards) >= data.r.shape[0]:
            raise ValueError(f"member_rewards name reward {max(self.member_rewards)}, the data has {data.r.shape[0]}")
        if self._sampler is None or self._sampler.n != data.n:
            self._sampler = Sampler(data.n, list(self.config.seeds), self.config.batch_size, self.device,
                                    masks=self._masks, reward_rows=self._reward_rows())
        history = []
        for s, a, r, s2, terminal in self._sampler.batches(data, steps):
            self.steps += 1
            logs = self.update(s, a, r, s2, terminal)
            members = logs.pop(MEMBER_LOSSES, None)
            if self.steps % log_every == 0 or self.steps == 1:
                history.append({"step": self.steps, **logs})
                if members is not None:
                    self.member_history.append({"step": self.steps, **{k: v.tolist() for k, v in members.items()}})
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

    def payload(self) -> dict:
        """What a checkpoint holds: weights only, with the config and the network input (features,
        support, encoding, normalisation): loadable with weights_only=True (`from_payload`)."""
        state = {name: m.state_dict() for name, m in self.modules().items()}
        return {"format_version": FORMAT_VERSION, "algorithm": self.name,
                "config": json.dumps(self.config.as_dict(), sort_keys=True), "features": list(self.features),
                "inputs": self.inputs.to_json(), "steps": self.steps, "state": state}

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(self.payload(), path)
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
