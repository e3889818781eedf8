"""A small on-disk cache of derived arrays, so a new process reuses what an earlier one computed.

A fresh ``favor rearrange`` process otherwise rebuilds, for instance, the voxels of every object it
touches (hundreds of milliseconds each).  Entries are ``.npz`` files under
``<cache_dir>/<kind>/<key>.npz`` (``FAVOR_CACHE_DIR``, default ``~/.cache/favor``), written
atomically (a temporary file renamed into place), so concurrent workers never read half a file.
The key must name everything the value depends on (a content hash and the parameters) and the
``kind`` carries a format version.  A cache that cannot be read or written (read-only home, a
damaged file) is skipped with one warning: the value is computed as if there were none.
``FAVOR_DISK_CACHE=0`` turns it off.
"""

from __future__ import annotations

import logging
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)
_warned = False


def cache_root() -> Path | None:
    """The cache folder, or ``None`` when the disk cache is off."""
    from favor.settings import get_settings

    s = get_settings()
    if not s.disk_cache:
        return None
    return s.cache_dir if s.cache_dir is not None else Path.home() / ".cache" / "favor"


def _path(kind: str, key: str) -> Path | None:
    root = cache_root()
    return None if root is None else root / kind / f"{key}.npz"


def _warn(what: str, e: Exception) -> None:
    global _warned
    if not _warned:
        log.warning("favor disk cache: cannot %s (%s); computing without it", what, e)
        _warned = True


def load(kind: str, key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored under ``(kind, key)``, or ``None`` (absent, off, unreadable)."""
    path = _path(kind, key)
    if path is None or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        _warn(f"read {path}", e)
        return None


def store(kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
    """Store ``arrays`` under ``(kind, key)`` (atomically; errors only warn)."""
    path = _path(kind, key)
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            named: dict[str, Any] = dict(arrays)  # names → arrays (savez's own keywords are not among them)
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **named)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as e:
        _warn(f"write {path}", e)


__all__ = ["cache_root", "load", "store"]
