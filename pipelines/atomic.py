"""Atomic file writes: a reader never finds a half-written file under its final name."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(target: Path, remove_new_folders: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside `target`; rename it onto `target` only if the block succeeds.

    With `remove_new_folders`, the folders made for it are removed again when the block fails, so
    that a refused write (a drop streamed into the lake while it is checked) leaves no trace."""
    target = Path(target)
    new_folders = [p for p in (target.parent, *target.parent.parents) if not p.exists()] if remove_new_folders else []
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    done = False
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; give the file ordinary permissions
        os.replace(tmp_path, target)
        done = True
    finally:
        if tmp_path.exists():
            tmp_path.unlink()
        if not done:
            for folder in new_folders:  # deepest first
                try:
                    folder.rmdir()
                except OSError:  # not empty: someone else wrote there meanwhile
                    break


def write_atomic(target: Path, writer: Callable[[Path], object]) -> Path:
    """Call `writer(tmp_path)` and move the result onto `target` atomically."""
    with atomic_path(target) as tmp:
        writer(tmp)
    return Path(target)


def write_text_atomic(target: Path, text: str) -> Path:
    return write_atomic(target, lambda p: p.write_text(text, encoding="utf-8"))


@contextlib.contextmanager
def atomic_dir(target: Path, first_wins: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside `target`; it replaces `target` as a whole on success.

    Used for outputs made of several files (a drop, a SUMO network) so that either all of
    them appear or none does. `first_wins` is for a folder named by its content (a cache): when
    another process published `target` while this one built it, that copy is as good as this one,
    so this one is dropped instead of replacing it (two training workers built the same network at
    once, and the slower one's rename failed with "Directory not empty").
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        if first_wins:
            try:
                os.rename(tmp, target)  # fails, atomically, where a non-empty target exists
            except OSError:
                if not target.is_dir():
                    raise
        elif target.exists():
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            os.replace(target, old)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
