"""The model registry: every trained policy as a version — a checkpoint named by its sha256 and a
card with its lineage — plus aliases (`champion`, `challenger`) that move only through the gate.

Layout under `$ILSG_HOME/registry/`: `checkpoints/<sha256>.pt` (weights only), `cards/<version>.json`
(the index: the warehouse loads them into DuckDB), `aliases.json`, and `promotions.json` — every
move of an alias with the metrics it was decided on. Loading verifies the checkpoint's sha256 against its card before torch sees a byte.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import re
import shutil
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from pipelines import driving_criteria as criteria
from pipelines.atomic import write_atomic, write_text_atomic
from pipelines.hashing import file_sha256
from pipelines.paths import DataRoot, code_version  # noqa: F401  (code_version: part of this API)

CARD_FORMAT_VERSION = 1
#: The E1 safety metrics the promotion gate compares with the alias's holder (lower is better).
GATE_METRICS = ("near_miss_2s", "near_miss_05s", "collisions")
#: The driving metrics the gate compares with plain IDM in the same runs: a policy that does not
#: bring its CAVs to the stop line fails whatever its TTC (a stalled vehicle has no conflicts), and
#: so does one the safety law drives (its TTC is the law's). The criteria are
#: `pipelines.driving_criteria`'s, the same as `ilsg drive-check`'s and the reports'.
DRIVING_METRICS = ("reached_line_share", "travel_time_mean", "shield_share")
ALIASES = ("champion", "challenger")
_VERSION = re.compile(r"^(?P<algo>[a-z0-9]+)-v(?P<n>\d+)$")


#: What of `models.algorithm.training_machine()` decides a training's numbers: the CPU (its name, and its
#: family and model numbers, which tell a Zen 4 from a Zen 5 that share the name and the units), its
#: bf16 unit and vector width (which kernels run), torch's threads (those training runs with) and version.
#: `Registry.find_trained` reuses a version only from a machine that agrees on all of them.
DETERMINISM_KEYS = ("cpu", "cpu_family", "cpu_model_number", "bf16_unit", "cpu_capability", "threads", "torch")


class RegistryError(ValueError):
    pass


def is_version(ref: str) -> bool:
    """Whether `ref` names a version ('crr-v3') rather than an alias or a file."""
    return _VERSION.match(ref) is not None


@dataclass(frozen=True)
class Registry:
    root: DataRoot

    @property
    def base(self) -> Path:
        return self.root.registry

    def _cards(self) -> Path:
        return self.base / "cards"

    def _aliases_path(self) -> Path:
        return self.base / "aliases.json"

    def _promotions_path(self) -> Path:
        return self.base / "promotions.json"

    def aliases(self) -> dict[str, str]:
        p = self._aliases_path()
        return json.loads(p.read_text()) if p.exists() else {}

    def promotions(self) -> list[dict]:
        """Every successful promotion, oldest first: alias, version, previous holder, time, reason and
        the candidate's and incumbent's metrics from the evaluation that decided it."""
        p = self._promotions_path()
        return json.loads(p.read_text()) if p.exists() else []

    def list(self) -> list[dict]:
        cards = [_read_card(p) for p in sorted(self._cards().glob("*.json"))] if self._cards().exists() else []
        aliases = self.aliases()
        for c in cards:
            c["aliases"] = sorted(a for a, v in aliases.items() if v == c["version"])
        return sorted(cards, key=lambda c: (c["algorithm"], int(_VERSION.match(c["version"])["n"])))

    def register(self, model, *, dataset_manifest: dict, history: list[dict], profile: str,
                 evaluation: dict | None = None, optuna: dict | None = None,
                 evaluation_curve: list[dict] | None = None, training: dict | None = None,
                 training_code: str | None = None) -> dict:
        """Write the model's checkpoint (named by the sha256 of the bytes written) and its card.

        `history` is the training curve (losses per logged step); `evaluation_curve` the SUMO
        evaluations made during training (rows of epoch, step, member, seed, return, ttc_mean, jerk_mean);
        `training` how it was trained when that is more than its config says (the ensemble of
        variants it was one part of); `training_code` the version of the code that trained it
        (`find_trained` matches it).
        """
        with tempfile.TemporaryDirectory(prefix="ilsg-register-") as tmp, self._lock():
            written = model.save(Path(tmp) / "model.pt")
            digest = file_sha256(written)
            target = self.base / "checkpoints" / f"{digest}.pt"
            if not target.exists():
                write_atomic(target, lambda p: shutil.copyfile(written, p))
            # The same weights from the same dataset and settings (a re-run: training is
            # deterministic per seed) are the version already there, not a new one.
            cards = self.list()
            hyperparameters = json.loads(json.dumps(model.config.as_dict()))  # as a card holds them
            for c in cards:
                if (c["sha256"] == digest and c.get("dataset_id") == dataset_manifest.get("dataset_id")
                        and c["hyperparameters"] == hyperparameters):
                    c.pop("aliases", None)
                    return c
            n = 1 + max((int(_VERSION.match(c["version"])["n"]) for c in cards if c["algorithm"] == model.name),
                        default=0)
            return self._write_card(f"{model.name}-v{n}", model, digest, dataset_manifest, history, profile,
                                    evaluation, optuna, evaluation_curve, training, training_code)

    def find_trained(self, algorithm: str, *, dataset_id: str, dataset_content: str | None, hyperparameters: dict,
                     steps: int, precision: str, training_code: str) -> dict | None:
        """The oldest version trained to exactly this spec — algorithm, dataset (what it was built from
        and the rows it holds), hyperparameters (the seeds among them), gradient steps, precision, the
        code that trained it and a machine whose kernels give the same numbers (`DETERMINISM_KEYS`
        of `models.algorithm.training_machine`) — whose checkpoint is here and intact; None if there is none.
        Training is deterministic per seed on such a machine, so training the spec again would give
        these weights (which `register` would return as this version), only hours later. A card
        without `training_code` or the dataset's content hash (older) never matches."""
        from models.algorithm import training_machine

        wanted = json.loads(json.dumps(hyperparameters))  # as a card holds them
        here = {k: training_machine()[k] for k in DETERMINISM_KEYS}
        for c in self.list():
            if (c["algorithm"] == algorithm and c.get("dataset_id") == dataset_id and dataset_content is not None
                    and c.get("dataset_content") == dataset_content and c["hyperparameters"] == wanted
                    and c.get("steps") == steps and c.get("precision") == precision
                    and c.get("training_code") is not None and c.get("training_code") == training_code
                    and {k: (c.get("machine") or {}).get(k) for k in DETERMINISM_KEYS} == here
                    and (self.base / c["checkpoint"]).is_file()
                    and file_sha256(self.base / c["checkpoint"]) == c["sha256"]):
                c.pop("aliases", None)
                return c
        return None

    @contextlib.contextmanager
    def _lock(self):
        """One writer at a time (runs side by side under the multiprocess executor): version
        numbers, aliases and the promotion history are read-modify-write."""
        self.base.mkdir(parents=True, exist_ok=True)
        with open(self.base / ".lock", "w") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def _write_card(self, version: str, model, digest: str, dataset_manifest: dict, history, profile, evaluation,
                    optuna, evaluation_curve, training=None, training_code=None) -> dict:
        from models.algorithm import training_machine  # torch; reading the registry does not need it

        card = {
            "format_version": CARD_FORMAT_VERSION, "version": version, "algorithm": model.name,
            "sha256": digest, "checkpoint": f"checkpoints/{digest}.pt",
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "hyperparameters": model.config.as_dict(), "seeds": list(model.config.seeds),
            "precision": model.precision, "machine": training_machine(), "state_features": list(model.features),
            "network_input": model.inputs.as_dict(), "support": model.inputs.support,
            "control_zone": dataset_manifest.get("control_zone"),
            "normalisation": {"columns": list(model.inputs.columns), "mean": list(model.inputs.mean),
                              "std": list(model.inputs.std)},
            "reward": dataset_manifest.get("mdp_config", {}).get("reward", {}),
            "dataset_id": dataset_manifest.get("dataset_id"), "dataset_content": dataset_manifest.get("content_hash"),
            "drops": dataset_manifest.get("drops", {}),
            "mdp_config_hash": dataset_manifest.get("mdp_config_hash"), "profile": profile,
            "optuna": optuna, "code_version": code_version(), "steps": model.steps,
            "training_curve": history, "evaluation_curve": evaluation_curve, "evaluation": evaluation,
            "training": training, "training_code": training_code,
        }
        write_text_atomic(self._cards() / f"{version}.json", json.dumps(card, indent=2, sort_keys=True))
        return card

    def card(self, ref: str) -> dict:
        """A version ('crr-v3') or an alias ('champion')."""
        version = self.aliases().get(ref, ref)
        path = self._cards() / f"{version}.json"
        if not path.exists():
            known = [c["version"] for c in self.list()] + sorted(self.aliases())
            raise RegistryError(f"no model version or alias {ref!r} in {self.base}; known: {known}")
        card = _read_card(path)
        if card.get("format_version") != CARD_FORMAT_VERSION:
            raise RegistryError(f"{path}: card format {card.get('format_version')} is not {CARD_FORMAT_VERSION}")
        return card

    def checkpoint(self, ref: str) -> Path:
        """The verified checkpoint file of a version or alias: refused if its bytes are not the card's."""
        card = self.card(ref)
        path = self.base / card["checkpoint"]
        if not path.exists():
            raise RegistryError(f"{card['version']}: checkpoint {path} is missing")
        digest = file_sha256(path)
        if digest != card["sha256"]:
            raise RegistryError(f"{card['version']}: checkpoint {path} is corrupt or was changed "
                                f"(sha256 {digest[:12]}… is not the card's {card['sha256'][:12]}…); refusing to load it")
        return path

    def load(self, ref: str, device: str = "cpu"):
        from models import load_checkpoint

        return load_checkpoint(self.checkpoint(ref), device=device)

    def promote(self, version: str, alias: str, candidate: dict, incumbent: dict | None, *,
                idm: dict | None, evaluated_holder: str | None | object = ...) -> tuple[bool, str]:
        """Move `alias` to `version` if, measured in the same evaluation, it drives against plain
        IDM's `idm` row (`driving_shortfalls`), had no collision, and is not worse than the alias's
        current holder on the E1 safety metrics (near-miss rates, collisions). `evaluated_holder`:
        the holder when the evaluation began (`incumbent` is its row); if the alias has moved since
        (another gate, `ilsg models promote`), the comparison is with the wrong version: refused."""
        if alias not in ALIASES:
            raise RegistryError(f"unknown alias {alias!r}; known: {list(ALIASES)}")
        with self._lock():
            return self._promote(version, alias, candidate, incumbent, idm, evaluated_holder)

    def _promote(self, version: str, alias: str, candidate: dict, incumbent: dict | None,
                 idm: dict | None, evaluated_holder: str | None | object = ...) -> tuple[bool, str]:
        self.card(version)
        current = self.aliases().get(alias)
        if current == version:
            return True, f"{version} already holds {alias}"  # no move, no history entry
        if evaluated_holder is not ... and current != evaluated_holder:
            return False, (f"{alias} moved to {current} while {version} was evaluated against "
                           f"{evaluated_holder or 'no holder'}: run the gate again")
        if float(candidate["collisions"]) > 0:
            return False, f"{version} had {int(candidate['collisions'])} collision(s): never given an alias"
        if idm is None:
            return False, f"{version}: an evaluation beside plain IDM in the same runs is needed to judge its driving"
        stalls = driving_shortfalls(candidate, idm)
        if stalls:
            return False, f"{version} does not drive: {'; '.join(stalls)}"
        if current is not None:
            if incumbent is None:
                return False, f"{alias} is {current}: an evaluation of both in the same run is needed"
            worse = [m for m in GATE_METRICS if _num(candidate.get(m)) > _num(incumbent.get(m)) + 1e-12]
            if worse:
                return False, f"{version} is worse than {current} on {', '.join(worse)}"
        reason = ("drives like IDM; " + ("no previous holder" if current is None
                                         else f"not worse than {current} on {', '.join(GATE_METRICS)}"))
        aliases = {**self.aliases(), alias: version}
        write_text_atomic(self._aliases_path(), json.dumps(aliases, indent=2, sort_keys=True))
        # The alias first, then its history: a crash in between loses one history entry, never
        # records a move that did not happen.
        entry = {"alias": alias, "version": version, "previous": current,
                 "utc": datetime.now(timezone.utc).isoformat(timespec="seconds"), "reason": reason,
                 "candidate": _plain(candidate), "incumbent": _plain(incumbent) if incumbent is not None else None,
                 "idm": _plain(idm)}
        history = [*self.promotions(), entry]
        write_text_atomic(self._promotions_path(), json.dumps(history, indent=2, sort_keys=True))
        return True, f"{alias} -> {version}"


def driving_shortfalls(candidate: dict, idm: dict) -> list[str]:
    """What keeps a candidate from counting as a policy that drives, against plain IDM's row from
    the same runs, by `pipelines.driving_criteria` (empty: it drives). Missing values fail: a
    policy whose CAVs never reach the stop line has no travel time to compare."""
    out = []
    reached, ref = candidate.get("reached_line_share"), idm.get("reached_line_share")
    if not criteria.reached_enough(reached):
        out.append(f"reached_line_share {_fmt(reached)} is below {criteria.REACHED_MIN:g}")
    if not criteria.reached_as_many(reached, ref):
        out.append(f"reached_line_share {_fmt(reached)} is more than {criteria.REACHED_MARGIN:g} below IDM's {_fmt(ref)}")
    tt, tt_ref = candidate.get("travel_time_mean"), idm.get("travel_time_mean")
    if not criteria.fast_enough(tt, tt_ref):
        out.append(f"zone travel time {_fmt(tt)} s exceeds {criteria.TRAVEL_TIME_RATIO:g}× IDM's {_fmt(tt_ref)} s")
    shield = candidate.get("shield_share")
    if not criteria.within_shield_limit(shield):
        out.append(f"the safety law cut {_fmt(shield)} of its decisions (at most {criteria.SHIELD_MAX:g}): the law, "
                   "not the policy, drove")
    return out


def _read_card(path: Path) -> dict:
    """A card file, or a one-line RegistryError naming it when it is not a card (bad JSON, not an object)."""
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise RegistryError(f"{path}: not a readable model card ({str(e).splitlines()[0]})") from None
    if (not isinstance(card, dict) or not isinstance(card.get("version"), str) or not _VERSION.match(card["version"])
            or not isinstance(card.get("algorithm"), str)):
        raise RegistryError(f"{path}: not a model card (a JSON object with a 'version' such as 'crr-v1' "
                            "and an 'algorithm')")
    return card


def _num(x) -> float:
    """A gate metric as a number: a near-miss rate that is undefined (no step closed on a leader) counts as 0."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return 0.0
    return float(x)


def _fmt(x) -> str:
    return "none" if x is None else f"{float(x):.3g}"


def _plain(metrics: dict) -> dict:
    """A metrics row as strict JSON: numbers, strings, booleans; NaN and infinities as null."""
    out = {}
    for k, v in metrics.items():
        if hasattr(v, "item"):  # numpy scalars
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        elif not isinstance(v, (str, int, float, bool, type(None))):
            v = str(v)
        out[str(k)] = v
    return out
