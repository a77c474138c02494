"""The user's cache folder for what the project computes once and keeps: numba's machine code
(`quadmodel.jit`) and the lossy-link LQR designs (`flight.lqr_tracking.lossy_link_gain`).

`$XDG_CACHE_HOME/quadsitl/` or `~/.cache/quadsitl/`, one sub-folder per kind and version of the
contents. What is kept there is only ever a copy of what the code would compute again: a folder
that cannot be made or written gives None, and the callers then compute every time.
"""
from __future__ import annotations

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
