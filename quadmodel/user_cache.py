"""The user's cache folder for what the project computes once and keeps: numba's machine code
(`quadmodel.jit`) and the lossy-link LQR designs (`flight.lqr_tracking.lossy_link_gain`).

`$XDG_CACHE_HOME/quadsitl/` or `~/.cache/quadsitl/`, one sub-folder per kind and version of the
contents. What is kept there is only ever a copy of what the code would compute again: a folder
that cannot be made or written gives None, and the callers then compute every time.
"""
from __future__ import annotations

import hashlib
import os


def folder(name: str) -> str | None:
    """The cache sub-folder `name`, created; None when it cannot be made or written."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.path.join(base, "quadsitl", name)
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    return path if os.access(path, os.W_OK) else None


def sources_hash(version: str, paths) -> str | None:
    """16 hex digits of a hash of `version` (the libraries' versions the contents depend on) and
    of the files at `paths` (the sources that compute them): the version part of a folder's name,
    so that any edit of those sources makes a fresh folder. None when a source cannot be read (an
    install without them): nothing is kept then, rather than a copy no edit would invalidate."""
    h = hashlib.sha256(version.encode())
    for path in paths:
        try:
            with open(path, "rb") as f:
                h.update(f.read())
        except OSError:
            return None
    return h.hexdigest()[:16]
