"""Where multicup keeps state that outlives a process: ``$MULTICUP_STATE_DIR``, by default
``~/.local/state/multicup``. The controllers' command records, the planner service's plan
records, the console's users file and each cell's credentials live under it."""

from __future__ import annotations

import os
from pathlib import Path


def default_state_dir() -> Path:
    """``$MULTICUP_STATE_DIR``, by default ``~/.local/state/multicup``."""
    base = os.environ.get("MULTICUP_STATE_DIR") or str(Path.home() / ".local/state/multicup")
    return Path(base)


def default_credentials_dir(cell: str) -> Path:
    """A cell's credentials folder by default: ``<state dir>/cells/<cell>``
    (:mod:`robot_bridge.network.cell_credentials`)."""
    return default_state_dir() / "cells" / cell
