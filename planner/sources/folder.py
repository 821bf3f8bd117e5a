"""A folder of saved scenes (``*.npz``, as ``multicup scenes generate`` writes them)."""

from __future__ import annotations

from pathlib import Path

from planner.errors import InputFileError
from planner.scene import Scene


def load_scene_folder(folder: Path) -> list[Scene]:
    """Every ``*.npz`` scene of ``folder``, by file name. Raises :class:`InputFileError` when
    there is none (the message names ``--scenes``, the option that takes such a folder)."""
    files = sorted(folder.glob("*.npz"))
    if not files:
        raise InputFileError(
            f"--scenes {str(folder)!r}: no .npz scenes and not a Suction FCN folder; make "
            "some with 'multicup scenes generate'"
        )
    return [Scene.load(f) for f in files]
