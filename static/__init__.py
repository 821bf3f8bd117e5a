"""Presets and assets shipped with multicup (gripper TOML files, cell configs)."""

from importlib.resources import files
from pathlib import Path


def static_path(*parts: str) -> Path:
    """Path of a shipped asset, e.g. ``static_path("grippers", "two_cup.toml")``."""
    return Path(str(files(__name__).joinpath(*parts)))
