"""The MDP dataset over all drops: transitions with a train/validation split by episode,
normalisation statistics from the training split, and an id that names its inputs."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import polars as pl

from pipelines import features as F
from pipelines.atomic import write_atomic, write_text_atomic
from pipelines import lake
from pipelines.drops.ingest import DropMeta
from pipelines.drops.mdp import MdpConfig, assign_split
from pipelines.paths import DataRoot
from pipelines.sites import DEFAULT_SITE, get_site
from pipelines.support import control_zone, feature_support

DATASET_TABLE = "mdp_dataset"


@dataclass(frozen=True)
class Dataset:
    transitions: pl.DataFrame  # MdpTransitions columns + `split`
    stats: dict  # feature -> {mean, std, min, max} over the training split
    manifest: dict

    @property
    def dataset_id(self) -> str:
        return self.manifest["dataset_id"]


def normalisation_stats(train: pl.DataFrame) -> dict[str, dict[str, float]]:
    """Mean and std (std 1 where constant) of every state feature and of the action, on the training split."""
    out = {}
    for col in (*F.STATE_NAMES, "a"):
        s = train[col]
        std = float(s.std()) if s.len() > 1 else 0.0
        out[col] = {"mean": float(s.mean()), "std": std if std > 1e-9 or std != std else 1.0,
                    "min": float(s.min()), "max": float(s.max())}
        # A dataset that cannot be normalised cannot be written (issue #11: a speed of 1e308 made std inf).
        bad = {k: v for k, v in out[col].items() if not math.isfinite(v)}
        if bad:
            raise ValueError(f"the training split's statistics of {col!r} are not finite ({bad}): a drop holds "
                             "values no normalisation survives; the dataset is not written")
    return out


def build_dataset(parts: dict[str, pl.DataFrame], drop_hashes: dict[str, dict[str, str]],
                  cfg: MdpConfig, profile: str, site: str = DEFAULT_SITE) -> Dataset:
    """Concatenate the drops' transitions, split by episode, and describe the result: the manifest
    records the support the training split has and the control zone it defines (`pipelines.support`)."""
    if not parts:
        raise ValueError("no drop has MDP transitions yet: materialize mdp_transitions for a drop first")
    drops = sorted(parts)
    df = pl.concat([parts[d] for d in drops], how="vertical")
    split = assign_split(df["episode_id"], cfg.validation_share, cfg.split_seed)
    df = df.with_columns(split.alias("split"))
    train = df.filter(pl.col("split") == "train")
    if train.height == 0:
        raise ValueError("the training split is empty: lower validation_share or add drops")
    ident = json.dumps({"drops": {d: drop_hashes.get(d, {}) for d in drops}, "mdp": cfg.as_dict()},
                       sort_keys=True)
    dataset_id = hashlib.sha256(ident.encode()).hexdigest()[:16]
    episodes = df.group_by("split").agg(pl.col("episode_id").n_unique()).iter_rows()
    stats = normalisation_stats(train)
    support = feature_support(stats)
    manifest = {
        "dataset_id": dataset_id,
        "content_hash": content_hash(df),
        "drops": {d: drop_hashes.get(d, {}) for d in drops},
        "mdp_config": cfg.as_dict(),
        "mdp_config_hash": cfg.config_hash(),
        "state_features": list(cfg.state_features()),
        "profile": profile,
        "rows": df.height,
        "episodes": {k: int(v) for k, v in episodes},
        "rows_by_split": {k: int(v) for k, v in df.group_by("split").len().iter_rows()},
        "site": site,
        "support": support,
        "control_zone": control_zone(get_site(site), support),
    }
    return Dataset(df, stats, manifest)


def content_hash(df: pl.DataFrame) -> str:
    """A hash of every row (and column) of the transitions, split included: what a dataset holds,
    where `dataset_id` names what it was built from (the drops' files and the MDP config, not the
    code that built the transitions, nor whether the lake's transitions were rebuilt since). Polars'
    row hash with fixed seeds: the same rows give the same hash on one polars version."""
    rows = df.hash_rows(seed=0).to_numpy()
    return hashlib.sha256(",".join(df.columns).encode() + rows.tobytes()).hexdigest()[:16]


def dataset_over_drops(root: DataRoot, drops: list[str], cfg: MdpConfig, profile: str) -> Dataset:
    """The dataset of the drops' MDP transitions in the lake; the drops must share one site."""
    parts = {d: lake.MDP_TRANSITIONS.read(root, d) for d in drops}
    hashes, sites = {}, {}
    for d in drops:
        manifest = lake.DROP_MANIFEST.read(root, d)
        hashes[d], sites[d] = DropMeta.file_hashes(manifest), str(manifest["site"][0])
    if len(set(sites.values())) > 1:
        raise ValueError(f"the drops come from different sites ({sites}): one dataset, one intersection")
    return build_dataset(parts, hashes, cfg, profile, *set(sites.values()))


def variant_table(name: str) -> str:
    """Where the dataset of an ablated or re-weighted MDP (experiments E3, E4) lives in the lake."""
    return f"{DATASET_TABLE}_variants/{name}"


def write_dataset(root: DataRoot, ds: Dataset, table: str = DATASET_TABLE) -> Path:
    """Replace the dataset: its parquet, then stats.json and manifest.json beside it."""
    base = root.lake_table(table)
    path = base / "part-0.parquet"
    write_atomic(path, lambda tmp: ds.transitions.write_parquet(tmp, compression="zstd"))
    write_text_atomic(base / "stats.json", json.dumps(ds.stats, indent=2, sort_keys=True))
    write_text_atomic(base / "manifest.json", json.dumps(ds.manifest, indent=2, sort_keys=True))
    return path


def read_manifest(root: DataRoot, table: str = DATASET_TABLE) -> dict:
    """The dataset's manifest alone (its id, drops, support and control zone), without its rows."""
    path = root.lake_table(table) / "manifest.json"
    if not path.exists():
        raise FileNotFoundError(f"no MDP dataset at {path.parent}: materialize mdp_dataset first")
    return json.loads(path.read_text())


def read_dataset(root: DataRoot, table: str = DATASET_TABLE) -> Dataset:
    base = root.lake_table(table)
    if not (base / "manifest.json").exists():
        raise FileNotFoundError(f"no MDP dataset at {base}: materialize mdp_dataset first")
    return Dataset(pl.read_parquet(base / "part-0.parquet", glob=False), json.loads((base / "stats.json").read_text()),
                   json.loads((base / "manifest.json").read_text()))
