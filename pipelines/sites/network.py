"""Building a site's SUMO network from its plain XML sources, cached under the data root.

The cache key is the hash of the sources, the netconvert options and SUMO's version, so an
edited source (or a new SUMO) rebuilds the network and an unchanged one reuses it.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import sumo

from pipelines.atomic import atomic_dir
from pipelines.paths import DataRoot
from pipelines.sites import Site

SOURCE_SUFFIXES = ("nod", "edg", "con", "tll")
NETCONVERT_OPTIONS = (
    "--offset.disable-normalization", "true",  # keep the site's coordinates (origin at the centre)
    "--no-turnarounds", "true",
    "--junctions.corner-detail", "5",
)


def sumo_binary(name: str = "sumo") -> str:
    """Path of a SUMO tool (sumo, netconvert) from the eclipse-sumo wheel."""
    path = Path(sumo.SUMO_HOME) / "bin" / name
    if not path.exists():
        raise FileNotFoundError(f"SUMO tool {name!r} not found at {path}; is eclipse-sumo installed?")
    return str(path)


def load_libsumo():
    """libsumo (one simulation per process), imported on first use, never at module import.

    Its import prints a pyarrow-version notice on stdout (the wheel is built against libarrow
    23; parquet works with pyarrow 26, STACK-NOTES), which would corrupt `--json` output and
    progress bars: it goes to the debug log instead.
    """
    if "libsumo" not in sys.modules:
        notice = io.StringIO()
        with contextlib.redirect_stdout(notice):
            import libsumo  # noqa: F401
        if notice.getvalue().strip():
            logging.getLogger(__name__).debug("libsumo: %s", notice.getvalue().strip())
    return sys.modules["libsumo"]


@lru_cache(maxsize=1)
def sumo_version() -> str:
    out = subprocess.run([sumo_binary("sumo"), "--version"], capture_output=True, text=True, check=True)
    return out.stdout.splitlines()[0].strip()


def network_sources(site: Site) -> list[Path]:
    sources = [site.network_dir / f"site.{suffix}.xml" for suffix in SOURCE_SUFFIXES]
    missing = [str(p) for p in sources if not p.exists()]
    if missing:
        raise FileNotFoundError(f"site {site.name!r} is missing network sources: {missing}")
    return sources


def network_key(site: Site) -> str:
    h = hashlib.sha256()
    for path in network_sources(site):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    h.update(" ".join(NETCONVERT_OPTIONS).encode())
    h.update(sumo_version().encode())
    return h.hexdigest()[:16]


def build_network(site: Site, root: DataRoot) -> Path:
    """The site's `.net.xml`, built with netconvert only when its sources changed."""
    key = network_key(site)
    target_dir = root.cache / "networks" / site.name / key
    net = target_dir / f"{site.name}.net.xml"
    if net.exists():
        return net
    nod, edg, con, tll = network_sources(site)
    with atomic_dir(target_dir, first_wins=True) as tmp:  # named by its sources: any copy will do
        cmd = [
            sumo_binary("netconvert"),
            "--node-files", str(nod), "--edge-files", str(edg),
            "--connection-files", str(con), "--tllogic-files", str(tll),
            *NETCONVERT_OPTIONS,
            "--output-file", str(tmp / net.name),
        ]
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"netconvert failed for site {site.name!r}:\n{result.stderr.strip()}")
    return net


#: SUMO's link-state characters as the drone data's signal states (G, Y, R): the one mapping the
#: synthetic drops and the simulation's SPaT both read.
SUMO_STATE_LETTER = {"G": "G", "g": "G", "y": "Y", "Y": "Y", "r": "R", "R": "R", "s": "R", "u": "Y", "o": "R", "O": "R"}
