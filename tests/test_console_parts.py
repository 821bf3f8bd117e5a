"""The console's parts without the app or a browser: control, the planner worker, the
explanations, picked objects taken out of a scene, and the panel texts."""

from __future__ import annotations

import html
import re
import threading
import time

import numpy as np
import pytest

from console.access.control import ControlArbiter, ControlError, ControlState
from console.screen import explain
from console.screen.explain import ranked_table, stage_table, why_no_multi_text
from console.screen.panels import held_text, recovery_text, status_line
from console.session.worker import PlanWorker
from planner import Gripper, PlannerConfig, plan
from planner.sim.builtin import builtin_scene
from planner.sim.editing import remove_picked


def test_control_is_held_by_one_browser() -> None:
    a = ControlArbiter()
    assert a.request(1) and a.holds(1)
    assert not a.request(2) and a.state.waiting == (2,)
    with pytest.raises(ControlError, match="browser 1 holds control"):
        a.check(2, "approve")
    a.check(1, "approve")
    assert a.release(2) == 1  # only the holder can hand over
    assert a.release(1) == 2 and a.holds(2)
    assert a.disconnect(2) is None and a.state.holder is None
    with pytest.raises(ControlError, match="nobody holds control"):
        a.check(1, "approve")


def test_worker_drops_superseded_requests() -> None:
    scene = builtin_scene("two_boxes")
    g = Gripper.load("two_cup")
    done: list[int] = []
    ev = threading.Event()

    def on_done(job, result, error, ms):  # type: ignore[no-untyped-def]
        assert error is None and result is not None and ms > 0
        done.append(job.seq)
        ev.set()

    w = PlanWorker(on_done)
    try:
        seqs = [w.submit(scene, g, PlannerConfig()) for _ in range(5)]
        deadline = time.monotonic() + 30
        while (not done or done[-1] != seqs[-1]) and time.monotonic() < deadline:
            ev.wait(0.1)
            ev.clear()
        assert done[-1] == seqs[-1]
        assert len(done) < 5 and w.superseded >= 1  # older requests were never drawn
    finally:
        w.close()


def test_explanations_name_the_stage() -> None:
    g = Gripper.load("two_cup")
    cfg = PlannerConfig()
    sphere = plan(builtin_scene("sphere"), g, cfg)
    text = why_no_multi_text(sphere, cfg)
    assert "normal check" in text and "single cup" in text
    assert "| normal check |" in stage_table(sphere)
    boxes = plan(builtin_scene("two_boxes"), g, cfg)
    assert why_no_multi_text(boxes, cfg) == ""
    table = ranked_table(boxes, 0)
    assert "**1**" in table and "| multi | 2 |" in table
    empty = plan(builtin_scene("two_boxes").with_affordance(np.zeros((480, 640), np.float32)), g)
    assert "points" in why_no_multi_text(empty, cfg) and ranked_table(empty, 0) == "_no grasps_"
    with pytest.deprecated_call():
        assert explain.why_no_multi(sphere, cfg) == text  # the old name, for one release


def test_remove_picked_takes_the_objects_out() -> None:
    scene = builtin_scene("two_boxes")
    r = plan(scene, Gripper.load("two_cup"))
    after = remove_picked(scene, r.best, r.artifacts.clusters)
    assert (after.truth["object_id"] > 0).sum() == 0  # both boxes were under the cups
    assert after.affordance.max() == 0
    again = plan(after, Gripper.load("two_cup"))
    assert again.best is None


def shown(markdown: str) -> str:
    """What a reader sees of markdown holding :func:`console.screen.markup.inert` text: its
    backslash escapes and entities resolved, its word joiners gone."""
    text = re.sub(r"\\([!-/:-@\[-`{-~])", r"\1", markdown)
    return html.unescape(text).replace("\u2060", "")


def test_panel_texts_for_a_held_part_and_an_unfinished_cycle() -> None:
    from robot_bridge.bridge import Recovery

    rec = Recovery("c-9", "p-1", "lift", (1,), ("arm stopped", "cups [0] off"), "c-9 unfinished")
    assert held_text((0, 2)) == "part held on cups 0, 2: place or release"
    assert shown(recovery_text(rec)) == (
        "unfinished cycle c-9 (process ended mid-cycle), last step lift; the cell was brought "
        "to a safe state: arm stopped; cups [0] off"
    )
    line = status_line(
        "cell1", {"arm": True, "valve": False}, ControlState(3, (4,)), "manual", True, (1,), rec
    )
    assert "arm up · valve **DOWN** · control: browser 3 (waiting: 4)" in line
    named = status_line(
        "cell1", {}, ControlState(3, (4,)), "manual", False, who=lambda c: f"a_b (operator) #{c}"
    )
    # A person's name is an outside string: shown, never markdown.
    assert "control: a_b (operator) #3 (waiting: a_b (operator) #4) · mode **manual**" in shown(
        named
    )
    assert "a\\_b" in named  # the underscore is escaped in the markdown itself
    assert "E-STOP ACTIVE" in line and "part held on cups 1: place or release" in line
    assert "unfinished cycle c-9" in shown(line)
