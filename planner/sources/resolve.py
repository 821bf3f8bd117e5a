"""Where a scene comes from: ``builtin:NAME``, ``generated:SET[:SEED]``, a Suction FCN folder,
a project ``.npz`` file, or the bytes of an upload (``.npz`` or a zipped Suction FCN folder).

The command line and the console both resolve scene sources here, so both accept the same
sources and refuse bad ones with the same :class:`~planner.errors.InputFileError` messages.
"""

from __future__ import annotations

import io
import tempfile
import zipfile
from pathlib import Path

from planner._moved import moved_names
from planner.errors import InputFileError
from planner.scene import Scene, apply_affordance
from planner.sources.files import load_scene, load_suction_fcn

BUILTIN_PREFIX = "builtin:"
GENERATED_PREFIX = "generated:"

MAX_UPLOAD_BYTES = 512 * 2**20
"""Largest upload, and largest total size of a zip upload's members once extracted."""

MAX_ZIP_MEMBERS = 1000
"""A Suction FCN folder has six files; more than this is not one."""


def parse_generated(source: str) -> tuple[str, int]:
    """``generated:SET[:SEED]`` -> (set, seed)."""
    parts = source[len(GENERATED_PREFIX) :].split(":")
    try:
        return parts[0], int(parts[1]) if len(parts) > 1 else 0
    except ValueError as exc:
        raise InputFileError(
            f"scene {source!r}: expected generated:SET[:SEED] with an integer "
            "seed, e.g. generated:boxes:3"
        ) from exc


def resolve_scene(source: str, affordance: str | None = None, cup_radius: float = 0.01) -> Scene:
    """A scene from ``builtin:NAME``, ``generated:SET[:SEED]``, a Suction FCN folder or a
    ``.npz`` file; ``affordance`` (see :func:`apply_affordance`) replaces its map."""
    if source.startswith(BUILTIN_PREFIX) and not (affordance or "").startswith("learned"):
        from planner.sim.builtin import builtin_scene

        return builtin_scene(source[len(BUILTIN_PREFIX) :], affordance or "truth")
    if source.startswith(BUILTIN_PREFIX):
        from planner.sim.builtin import builtin_scene

        scene = builtin_scene(source[len(BUILTIN_PREFIX) :], "truth")
    elif source.startswith(GENERATED_PREFIX):
        from planner.sim.bins import generate_bin

        obj_set, seed = parse_generated(source)
        # Seen from 0.8 m, as the default cell's camera sees its tote.
        scene = generate_bin(obj_set, seed, camera_height=0.8)[0]
    else:
        scene = load_scene(source)
    return apply_affordance(scene, affordance, cup_radius)


def read_upload(name: str, data: bytes) -> Scene:
    """A scene from an uploaded file's name and bytes: a ``.npz`` written by ``Scene.save``
    or a ``.zip`` holding a Suction FCN folder (anywhere inside it).

    Raises :class:`InputFileError` for anything else, a corrupt file, or an upload over
    ``MAX_UPLOAD_BYTES`` (zip members counted once extracted).
    """
    if len(data) > MAX_UPLOAD_BYTES:
        raise InputFileError(
            f"upload {name!r}: found {len(data)} bytes, expected at most {MAX_UPLOAD_BYTES}"
        )
    with tempfile.TemporaryDirectory(prefix="multicup-upload-") as tmp_name:
        tmp = Path(tmp_name)
        if name.endswith(".npz"):
            path = tmp / "scene.npz"
            path.write_bytes(data)
            scene = Scene.load(path)
            return Scene.from_arrays(
                scene.depth,
                scene.K,
                scene.affordance,
                scene.color,
                scene.T_world_camera,
                Path(name).stem if scene.name == "scene" else scene.name,
                truth=scene.truth,
            )
        if name.endswith(".zip"):
            _extract_zip(name, data, tmp)
            folders = sorted(p.parent for p in tmp.rglob("test-image.depth.png"))
            if not folders:
                raise InputFileError(
                    f"upload {name!r}: no Suction FCN layout inside, expected "
                    "test-image.depth.png and the other files of that layout"
                )
            return load_suction_fcn(folders[0])
    raise InputFileError(
        f"upload {name!r}: expected a .npz scene or a .zip of a Suction FCN folder"
    )


def _extract_zip(name: str, data: bytes, dest: Path) -> None:
    """Extract a zip upload into ``dest``, refusing corrupt archives and zip bombs."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            members = z.infolist()
            total = sum(m.file_size for m in members)
            if len(members) > MAX_ZIP_MEMBERS or total > MAX_UPLOAD_BYTES:
                raise InputFileError(
                    f"upload {name!r}: found {len(members)} members of {total} bytes in all, "
                    f"expected at most {MAX_ZIP_MEMBERS} members and {MAX_UPLOAD_BYTES} bytes"
                )
            # extractall drops absolute paths and ".." components, so nothing lands outside.
            z.extractall(dest)
    except InputFileError:
        raise
    except Exception as exc:
        # BadZipFile, CRC errors, truncated members (EOFError), unsupported compression
        # (NotImplementedError) and the like: the upload is not a readable zip.
        raise InputFileError(
            f"upload {name!r}: not a readable zip ({type(exc).__name__}: {exc})"
        ) from exc


__all__ = [
    "BUILTIN_PREFIX",
    "GENERATED_PREFIX",
    "parse_generated",
    "read_upload",
    "resolve_scene",
]


# The names this module held before the split, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
