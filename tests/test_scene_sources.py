import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from planner import InputFileError, Scene
from planner.sources.resolve import GENERATED_PREFIX, parse_generated, read_upload, resolve_scene
from planner.sources.resolve import resolve_scene as resolve_here

K = np.array([[500.0, 0, 32], [0, 500.0, 24], [0, 0, 1]])


def test_cli_re_exports_the_same_functions() -> None:
    assert resolve_scene is resolve_here
    assert parse_generated(GENERATED_PREFIX + "boxes:3") == ("boxes", 3)
    with pytest.raises(InputFileError, match="integer"):
        parse_generated("generated:boxes:x")


def test_upload_npz_round_trip(tmp_path: Path) -> None:
    s = Scene.from_arrays(np.full((48, 64), 0.7), K, np.full((48, 64), 0.9), name="mine")
    s.save(tmp_path / "s.npz")
    got = read_upload("s.npz", (tmp_path / "s.npz").read_bytes())
    assert got.name == "mine" and np.array_equal(got.depth, s.depth)


def test_upload_zip_of_the_real_folder(real_dir: Path) -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for f in real_dir.iterdir():
            z.write(f, f"demo/{f.name}")
    assert read_upload("demo.zip", buf.getvalue()).shape == (480, 640)


@pytest.mark.parametrize(
    ("name", "data", "match"),
    [
        ("a.npz", b"PK\x03\x04junk", r"not a readable \.npz"),
        ("a.zip", b"not a zip", "not a readable zip"),
        ("a.txt", b"", r"expected a \.npz scene or a \.zip"),
    ],
)
def test_bad_uploads_are_refused(name: str, data: bytes, match: str) -> None:
    with pytest.raises(InputFileError, match=match):
        read_upload(name, data)


def test_zip_without_the_layout() -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("readme.txt", "hello")
    with pytest.raises(InputFileError, match="no Suction FCN layout"):
        read_upload("a.zip", buf.getvalue())
