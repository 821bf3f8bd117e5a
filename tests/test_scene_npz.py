"""A scene .npz is checked from its members' headers before anything is inflated: a deflate
bomb, unknown members, object arrays, shapes that do not fit and headers that lie are refused
with the file named and what was expected."""

from __future__ import annotations

import io
import time
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from numpy.lib import format as npy_format

from planner.errors import InputFileError
from planner.scene import Scene
from planner.scene_npz import MAX_NPZ_BYTES, check_scene_npz
from planner.sources.resolve import read_upload

K = np.array([[500.0, 0, 32], [0, 500.0, 24], [0, 0, 1]])


def arrays(**extra: object) -> dict[str, object]:
    d = np.full((48, 64), 0.5, np.float32)
    return {"depth": d, "K": K, "affordance": np.zeros_like(d), **extra}


def write(path: Path, **members: object) -> Path:
    np.savez(path, **members)  # type: ignore[arg-type]
    return path


def zeros_member(z: zipfile.ZipFile, name: str, shape: tuple[int, ...], dtype: str) -> None:
    """A member of zeros written in chunks: deflate shrinks it ~1000x, nothing is held."""
    with z.open(name, "w", force_zip64=True) as f:
        npy_format.write_array_header_1_0(
            f, {"descr": np.dtype(dtype).str, "fortran_order": False, "shape": shape}
        )
        left = int(np.prod(shape)) * np.dtype(dtype).itemsize
        chunk = bytes(1 << 24)
        while left > 0:
            f.write(chunk[: min(left, len(chunk))])
            left -= len(chunk)


def test_the_saved_layout_passes_and_loads(tmp_path: Path) -> None:
    d = np.full((48, 64), 0.5, np.float32)
    Scene.from_arrays(
        d,
        K,
        np.zeros_like(d),
        color=np.zeros((48, 64, 3), np.uint8),
        T_world_camera=np.eye(4),
        name="s",
        truth={"kinds": np.array(["box", "cyl"]), "object_id": np.ones((48, 64))},
    ).save(tmp_path / "s.npz")
    headers = check_scene_npz(tmp_path / "s.npz")
    assert headers["depth"].shape == (48, 64) and headers["truth_kinds"].dtype.kind == "U"
    assert Scene.load(tmp_path / "s.npz").truth["kinds"].tolist() == ["box", "cyl"]


def test_a_deflate_bomb_is_refused_before_it_is_inflated(tmp_path: Path) -> None:
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        zeros_member(z, "depth.npy", (20000, 15000), "<f4")  # 1.2 GB of zeros
        zeros_member(z, "K.npy", (3, 3), "<f8")
    assert path.stat().st_size < 10 * 2**20
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(InputFileError, match=r"bomb\.npz.*bytes once inflated, expected at"):
            Scene.load(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20 and time.perf_counter() - t0 < 5.0
    assert MAX_NPZ_BYTES < 20000 * 15000 * 4


def test_an_upload_bomb_under_the_total_is_refused_by_its_shape(tmp_path: Path) -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        zeros_member(z, "depth.npy", (10000, 10000), "<f4")  # 400 MB, > MAX_PIXELS pixels
        zeros_member(z, "K.npy", (3, 3), "<f8")
        zeros_member(z, "affordance.npy", (10000, 10000), "u1")
    with pytest.raises(
        InputFileError, match=r"depth has shape \(10000, 10000\), expected \(H, W\)"
    ):
        read_upload("bomb.npz", buf.getvalue())


def test_the_total_cap_is_a_parameter(tmp_path: Path) -> None:
    path = write(tmp_path / "s.npz", **arrays())
    with pytest.raises(InputFileError, match="expected at most 1000"):
        Scene.load(path, max_bytes=1000)


@pytest.mark.parametrize(
    ("members", "match"),
    [
        (arrays(extra=np.ones(3)), r"unknown array\(s\) \['extra'\]"),
        ({"depth": np.ones((4, 4))}, r"missing array\(s\) \['K', 'affordance'\]"),
        (arrays(affordance=np.zeros((48, 63))), r"affordance has shape \(48, 63\).*\(48, 64\)"),
        (arrays(color=np.zeros((48, 64))), r"color has shape \(48, 64\).*\(48, 64, 3\)"),
        (arrays(K=np.eye(4)), r"K has shape \(4, 4\).*expected \(3, 3\)"),
        (arrays(T_world_camera=np.eye(3)), r"T_world_camera has shape \(3, 3\)"),
        (arrays(depth=np.full((48, 64), "x")), r"depth has shape \(48, 64\) of <U1"),
        (arrays(K=np.eye(3, dtype=complex)), r"'K' has dtype complex128"),
        (arrays(name=np.array(["a", "b"])), r"name has shape \(2,\).*expected one string"),
        (arrays(depth=np.ones((2, 3, 4))), r"depth has shape \(2, 3, 4\), expected \(H, W\)"),
    ],
)
def test_a_wrong_layout_is_refused_from_the_headers(
    tmp_path: Path, members: dict[str, object], match: str
) -> None:
    with pytest.raises(InputFileError, match=match):
        Scene.load(write(tmp_path / "s.npz", **members))


def test_object_arrays_are_refused_without_unpickling(tmp_path: Path) -> None:
    path = tmp_path / "obj.npz"
    np.savez(path, **arrays(truth_x=np.array([{"a": 1}], dtype=object)))  # type: ignore[arg-type]
    with pytest.raises(InputFileError, match=r"'truth_x' has dtype object"):
        Scene.load(path)


def test_odd_members_and_lying_headers_are_refused(tmp_path: Path) -> None:
    good = io.BytesIO()
    np.savez(good, **arrays())  # type: ignore[arg-type]

    def variant(name: str, extra: tuple[str, bytes]) -> Path:
        path = tmp_path / name
        with zipfile.ZipFile(io.BytesIO(good.getvalue())) as src, zipfile.ZipFile(path, "w") as z:
            for m in src.infolist():
                z.writestr(m.filename, src.read(m))
            z.writestr(*extra)
        return path

    with pytest.warns(UserWarning, match="Duplicate name"):
        dup = variant("dup.npz", ("K.npy", b""))
    with pytest.raises(InputFileError, match=r"member 'K\.npy' twice"):
        Scene.load(dup)
    with pytest.raises(InputFileError, match=r"member '\.\./x\.npy', expected NAME\.npy"):
        Scene.load(variant("path.npz", ("../x.npy", b"")))
    header = io.BytesIO()
    npy_format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**6,)}
    )
    with pytest.raises(InputFileError, match=r"'truth_big' declares shape \(1000000,\)"):
        Scene.load(variant("lie.npz", ("truth_big.npy", header.getvalue() + bytes(8))))
    with pytest.raises(InputFileError, match=r"not a readable \.npz"):
        Scene.load(variant("garbled.npz", ("truth_g.npy", b"\x93NUMPY\x01\x00garbage")))


def test_a_plain_npy_is_not_a_scene(tmp_path: Path) -> None:
    path = tmp_path / "a.npz"
    np.save(path.with_suffix(".npy"), np.ones(3))
    path.with_suffix(".npy").rename(path)
    with pytest.raises(InputFileError, match=r"a\.npz.*not a readable \.npz"):
        Scene.load(path)
