"""The learned affordance: training lowers the loss and resumes exactly, the shipped model loads
and keeps the precision its model card states, bad model files are refused by name."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from planner.affordance.learned import (
    DEFAULT_MODEL_PATH,
    AffordanceNet,
    NetConfig,
    default_model,
    learned_affordance,
    load_model,
    save_model,
)
from planner.cli import main as cli_main
from planner.errors import InputFileError
from planner.learn.augment import make_batch
from planner.learn.data import Sample
from planner.learn.train import TrainConfig, masked_bce, train
from planner.sim.bins import generate_bin

CARD = Path(__file__).resolve().parents[1] / "docs" / "affordance-model-card.md"
MARGIN = 0.15
"""How far below the model card's figure the test bins' top-10 precision may fall (two bins
give a coarse estimate)."""


@pytest.fixture(scope="module")
def tiny_bin() -> Sample:
    scene, _ = generate_bin("boxes", 5, n_objects=4, width=160, height=120)
    return Sample(
        scene.depth, np.asarray(scene.truth["affordance"], np.float32), scene.K, None, scene.name
    )


def test_a_few_steps_lower_the_loss(tiny_bin: Sample) -> None:
    torch.manual_seed(0)
    cfg = NetConfig()
    net = AffordanceNet(cfg)
    x, y, m = make_batch([tiny_bin], np.random.default_rng(0), cfg, batch=2, crop=64)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    with torch.no_grad():
        before = float(masked_bce(net(x), y, m))
    for _ in range(25):
        loss = masked_bce(net(x), y, m)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(masked_bce(net(x), y, m))
    assert after < 0.9 * before


def test_training_resumes_where_it_stopped(
    tiny_bin: Sample, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = TrainConfig(steps=4, batch=2, crop=48, pool=2, pool_every=2, checkpoint_every=2)
    full = train([tiny_bin], tmp_path / "full.pt", cfg, progress=False, threads=1)
    assert full.resumed_from == 0

    import planner.learn.train as at

    calls = {"n": 0}
    real = at.random_crops

    def interrupted(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(at, "random_crops", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train([tiny_bin], tmp_path / "cut.pt", cfg, progress=False, threads=1)
    assert (tmp_path / "cut.pt.ckpt").is_file() and not (tmp_path / "cut.pt").exists()
    monkeypatch.setattr(at, "random_crops", real)
    resumed = train([tiny_bin], tmp_path / "cut.pt", cfg, progress=False, threads=1)
    assert resumed.resumed_from == 2
    a = load_model(tmp_path / "full.pt").net.state_dict()
    b = load_model(tmp_path / "cut.pt").net.state_dict()
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)


def _card_figure() -> float:
    m = re.search(r"test-bin top-10 precision:\s*\*{0,2}([0-9.]+)", CARD.read_text())
    assert m, f"{CARD} states no 'test-bin top-10 precision: X'"
    return float(m.group(1))


def test_shipped_model_keeps_its_card_precision() -> None:
    from planner.learn.topk import judge_points, precision_at, top_points

    model = default_model()
    assert model.path == str(DEFAULT_MODEL_PATH)
    assert DEFAULT_MODEL_PATH.stat().st_size <= 5 * 2**20
    p10 = []
    for obj_set, seed in (("boxes", 11), ("daily", 12)):
        scene, _ = generate_bin(obj_set, seed, width=320, height=240)
        aff = learned_affordance(scene.depth, scene.K, model=model)
        pts = top_points(aff, scene.depth, scene.K, 10)
        p10.append(precision_at(judge_points(scene, pts, 0.01), 10))
    assert float(np.mean(p10)) >= _card_figure() - MARGIN, p10


def test_any_resolution_and_holes() -> None:
    scene, _ = generate_bin("boxes", 6, n_objects=5, width=203, height=151)
    d = scene.depth.copy()
    d[40:60, 50:90] = 0.0
    a = learned_affordance(d, scene.K)
    assert a.shape == d.shape and a.dtype == np.float32
    assert a.min() >= 0.0 and a.max() <= 1.0
    assert (a[d == 0] == 0).all()
    assert a.max() > 0.5  # some carton top seals


def test_bad_model_files_are_named(tmp_path: Path) -> None:
    missing = tmp_path / "none.pt"
    with pytest.raises(InputFileError, match=r"none\.pt.*not found"):
        load_model(missing)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model at all")
    with pytest.raises(InputFileError, match=r"junk\.pt.*not a readable model file"):
        load_model(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(InputFileError, match=r"other\.pt.*format"):
        load_model(other)
    wrong = tmp_path / "wrong.pt"
    save_model(wrong, AffordanceNet(NetConfig(channels=(4, 8))), NetConfig(channels=(4, 8)), {})
    payload = torch.load(wrong, weights_only=True)
    payload["config"]["channels"] = [8, 16, 24, 32]
    torch.save(payload, wrong)
    with pytest.raises(InputFileError, match=r"wrong\.pt.*do not fit"):
        load_model(wrong)


def test_cli_learned_affordance(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["plan", "--scene", "builtin:two_boxes", "--affordance", "learned"]) in (0, 1)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00" * 10)
    code = cli_main(["plan", "--scene", "builtin:two_boxes", "--affordance", f"learned:{junk}"])
    assert code == 2
    assert "junk.pt" in capsys.readouterr().err


def test_every_compared_map_gets_only_the_depth_and_pose() -> None:
    """The side-by-side table compares maps on the planner's input: wiping the scene's truth
    changes none of them; only the labelled reference row uses the true object mask."""
    from planner.learn.topk import MAP_NAMES, scene_maps

    scene, _ = generate_bin("boxes", 5, n_objects=4, width=160, height=120)
    maps = scene_maps(scene)
    assert set(maps) == set(MAP_NAMES)
    blind = scene_maps(dataclasses.replace(scene, truth={}))
    assert "analytic_object_mask" not in blind
    for name, m in blind.items():
        np.testing.assert_array_equal(m, maps[name], err_msg=name)
    # The reference row does use the mask: off the objects it is 0.
    off = np.asarray(scene.truth["object_id"]) <= 0
    assert (maps["analytic_object_mask"][off] == 0).all() and (maps["analytic"][off] > 0).any()
