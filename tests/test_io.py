import shutil
from pathlib import Path

import numpy as np
import pytest

from planner import InputFileError, Scene
from planner.sources.files import SUCTION_FCN_FILES, load_scene, load_suction_fcn, read_png


def test_real_scene_layout(real_scene: Scene, real_dir: Path) -> None:
    assert real_scene.shape == (480, 640)
    assert real_scene.K[0, 0] == pytest.approx(616.52, abs=0.01)
    assert real_scene.K[1, 2] == pytest.approx(231.09, abs=0.01)
    raw = read_png(real_dir / "test-image.depth.png")
    # Deci-millimetres to metres.
    assert np.allclose(real_scene.depth, raw / 10000.0, atol=1e-6)
    valid = real_scene.depth > 0
    assert 0.3 < np.median(real_scene.depth[valid]) < 1.2
    assert real_scene.color is not None and real_scene.color.shape == (480, 640, 3)


def test_real_affordance_post_processing(real_scene: Scene, real_dir: Path) -> None:
    aff = real_scene.affordance
    assert aff.min() >= 0 and aff.max() <= 0.9999
    n = int(np.count_nonzero((aff > 0.5) & (real_scene.depth > 0)))
    assert 12000 < n < 24000  # the spec quotes about 18 000 affordable points
    # Background (depth equal to the empty tote's and colour unchanged) is zeroed before the
    # blur, so the far interior of the background holds no affordance.
    bg = read_png(real_dir / "test-background.depth.png") / 10000.0
    same = (bg > 0) & (np.abs(real_scene.depth - bg) <= 0.02)
    assert np.mean(aff[same] > 0.5) < 0.05


def test_without_post_processing_keeps_the_raw_map(real_dir: Path) -> None:
    raw = load_suction_fcn(real_dir, postprocess=False)
    assert raw.affordance.max() <= 0.9999
    assert np.count_nonzero(raw.affordance > 0.5) > np.count_nonzero(
        load_suction_fcn(real_dir).affordance > 0.5
    )


def test_missing_folder_and_files(tmp_path: Path, real_dir: Path) -> None:
    with pytest.raises(InputFileError, match="not found"):
        load_suction_fcn(tmp_path / "nope")
    partial = tmp_path / "partial"
    partial.mkdir()
    for f in SUCTION_FCN_FILES[:3]:
        shutil.copy(real_dir / f, partial / f)
    with pytest.raises(InputFileError, match="missing"):
        load_suction_fcn(partial)
    with pytest.raises(InputFileError, match="expected a Suction FCN folder"):
        load_scene(tmp_path / "nothing-here")


def test_graspnet_style_png_in_millimetres(tmp_path: Path) -> None:
    from PIL import Image

    from planner.sources.files import load_graspnet

    mm = np.full((48, 64), 700, np.uint16)
    mm[10:20, 10:20] = 650
    Image.fromarray(mm).save(tmp_path / "d.png")
    K = np.array([[500.0, 0, 32], [0, 500.0, 24], [0, 0, 1]])
    s = load_graspnet(tmp_path / "d.png", K)
    assert s.depth[0, 0] == pytest.approx(0.70) and s.depth[15, 15] == pytest.approx(0.65)
    assert s.affordance.shape == (48, 64)  # the analytic estimate, for want of a map


@pytest.mark.parametrize("cut", [0.1, 0.3, 0.5])
def test_corrupt_png_names_the_file(tmp_path: Path, cut: float) -> None:
    from PIL import Image

    Image.fromarray(np.full((40, 50), 7000, np.uint16)).save(tmp_path / "d.png")
    data = (tmp_path / "d.png").read_bytes()
    (tmp_path / "bad.png").write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(InputFileError, match=r"bad\.png.*not a readable PNG"):
        read_png(tmp_path / "bad.png")


def test_corrupt_results_and_mismatched_images(tmp_path: Path, real_dir: Path) -> None:
    folder = tmp_path / "fcn"
    shutil.copytree(real_dir, folder)
    (folder / "test-results.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 64)
    with pytest.raises(InputFileError, match=r"test-results\.h5"):
        load_suction_fcn(folder)
    from PIL import Image

    shutil.copy(real_dir / "test-results.h5", folder / "test-results.h5")
    Image.fromarray(np.zeros((10, 10), np.uint16)).save(folder / "test-background.depth.png")
    with pytest.raises(InputFileError, match="image shapes"):
        load_suction_fcn(folder)


@pytest.mark.parametrize(
    ("text", "why"),
    [("", "no numbers"), ("1 0 0\n0 1 0\n", r"shape \(2, 3\)"), ("1 2 x\n", "unreadable")],
)
def test_bad_intrinsics_file_names_the_problem_without_a_warning(
    tmp_path: Path, real_dir: Path, text: str, why: str
) -> None:
    import warnings

    folder = tmp_path / "fcn"
    shutil.copytree(real_dir, folder)
    (folder / "test-camera-intrinsics.txt").write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputFileError, match=rf"test-camera-intrinsics\.txt.*{why}"):
            load_suction_fcn(folder)


def test_a_png_bomb_is_refused_from_its_header(tmp_path: Path) -> None:
    import tracemalloc

    from PIL import Image

    # 25 million pixels (over MAX_PIXELS) of zeros: a few tens of kB on disk.
    Image.new("L", (5000, 5000)).save(tmp_path / "bomb.png")
    assert (tmp_path / "bomb.png").stat().st_size < 200_000
    tracemalloc.start()
    try:
        with pytest.raises(InputFileError, match=r"bomb\.png.*found 5000x5000 pixels"):
            read_png(tmp_path / "bomb.png")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 5 * 2**20  # the pixels were never decoded


def test_an_hdf5_bomb_is_refused_from_its_dataset_shape(tmp_path: Path, real_dir: Path) -> None:
    import tracemalloc

    import h5py

    folder = tmp_path / "fcn"
    shutil.copytree(real_dir, folder)
    with h5py.File(folder / "test-results.h5", "w") as f:
        # 300 MB declared, never written: chunked and compressed, the file stays tiny.
        f.create_dataset(
            "results",
            shape=(1, 3, 5000, 5000),
            dtype="f4",
            chunks=(1, 1, 500, 500),
            compression="gzip",
            fillvalue=0.0,
        )
    assert (folder / "test-results.h5").stat().st_size < 100_000
    tracemalloc.start()
    try:
        with pytest.raises(InputFileError, match=r"results: found shape \(1, 3, 5000, 5000\)"):
            load_suction_fcn(folder)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 2**20
