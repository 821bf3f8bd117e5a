"""Outside strings made inert for the console's markdown: whatever the text, a CommonMark parser
(markdown-it, with HTML on, as viser's client has it) finds one paragraph of plain text with
exactly that text, in a paragraph and in a table cell; a code block shows its rows verbatim.
The console's text functions run every outside value through it."""

from __future__ import annotations

import re
import unicodedata
from types import SimpleNamespace
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from markdown_it import MarkdownIt

from console.access.control import ControlState
from console.screen.explain import stage_table, why_no_multi_text
from console.screen.markup import MAX_CHARS, code_block, inert
from console.screen.panels import cycle_text, recovery_text, selection_text, status_line
from planner import PlannerConfig
from robot_bridge.bridge import Recovery

MD = MarkdownIt("commonmark", {"html": True}).enable("table")
WJ = "\u2060"
HOSTILE = (
    '<style>button{visibility:hidden !important}</style><iframe srcdoc="<script>parent.window'
    '.__pwned=1</script>"></iframe><img src=x onerror=alert(1)> **b** [l](javascript:x) `c` '
    "| cell | ``` ~~s~~ # h\n> q\n1. n www.evil.com https://e.com a@b.co &amp; \\"
)
MARKUP = {
    "html_inline",
    "html_block",
    "link_open",
    "image",
    "em_open",
    "strong_open",
    "s_open",
    "code_inline",
    "softbreak",
    "hardbreak",
}


def fake(**attributes: Any) -> Any:
    """A stand-in with only the attributes a text function reads."""
    return SimpleNamespace(**attributes)


def line(text: str) -> str:
    """What a reader should see of ``text``: one line, control and bidi characters as U+FFFD
    (the spec of :mod:`console.screen.markup`, written out again)."""
    s = re.sub(r"\r\n|[\n\r\v\f\x85\u2028\u2029]", " ", text).replace("\t", " ")
    bidi = "\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069"
    return "".join(
        "\ufffd" if c in bidi or unicodedata.category(c) in ("Cc", "Cs") else c for c in s
    )


def expected(text: str) -> str:
    return line(text.strip()).replace(WJ, "")


def inline_of(source: str) -> list:
    tokens = MD.parse(source)
    inline = [t for t in tokens if t.type == "inline"]
    assert len(inline) == 1, [t.type for t in tokens]
    return list(inline[0].children or [])


def text_of(children: list) -> str:
    assert not {c.type for c in children} & MARKUP, [c.type for c in children]
    return "".join(c.content for c in children).replace(WJ, "")


@settings(max_examples=300, deadline=None)
@given(st.text(min_size=1, max_size=80).filter(lambda s: bool(s.strip())))
def test_any_text_is_one_plain_paragraph_of_itself(text: str) -> None:
    md = inert(text)
    assert "<" not in md and ">" not in md and '"' not in md and "\n" not in md
    assert text_of(inline_of("x " + md)).strip() == ("x " + expected(text)).strip()


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet=st.characters(codec="ascii"), min_size=1, max_size=60))
def test_ascii_text_round_trips_exactly_in_a_paragraph_and_a_table_cell(text: str) -> None:
    clean = "".join(c if c.isprintable() else " " for c in text)
    want = " ".join(clean.split(" ")).strip()
    if not want:
        return
    assert text_of(inline_of("x " + inert(clean))) == "x " + want
    table = MD.parse(f"| a | b |\n| --- | --- |\n| {inert(clean)} | z |")
    cells = [t for t in table if t.type == "inline"]
    assert [text_of(list(c.children or [])) for c in cells] == ["a", "b", want, "z"]


def test_the_reported_payload_is_text() -> None:
    children = inline_of(inert(HOSTILE))
    assert text_of(children) == expected(HOSTILE)
    assert "<iframe" in text_of(children)
    assert MD.render(inert(HOSTILE)).count("<") == 2  # <p> and </p>


def test_links_emphasis_and_line_starts_are_not_syntax() -> None:
    for text in ("# heading", "> quote", "1. item", "- item", "+ x", "***", "===", "    code"):
        assert text_of(inline_of(inert(text))) == text.strip()
    assert inert("www.evil.com").startswith("www" + WJ)
    assert f":{WJ}\\/\\/" in inert("https://evil.com")
    assert f"{WJ}\\@" in inert("a@b.co")


def test_long_text_is_cut_and_bidi_overrides_are_shown_as_replacement() -> None:
    cut = text_of(inline_of(inert("a" * 2000)))
    assert len(cut) == MAX_CHARS and cut.endswith("\u2026")
    assert text_of(inline_of(inert("abc\u202egnp.exe"))) == "abc\ufffdgnp.exe"


@settings(max_examples=200, deadline=None)
@given(st.lists(st.text(max_size=40), min_size=1, max_size=5))
def test_a_code_block_shows_its_rows_verbatim(rows: list[str]) -> None:
    tokens = MD.parse(code_block(rows))
    assert [t.type for t in tokens] == ["fence"]
    assert tokens[0].content.split("\n")[:-1] == [line(r) for r in rows]


def test_a_row_with_backticks_cannot_close_the_block() -> None:
    block = code_block(["ok", "``` <iframe srcdoc=x></iframe>", "`````` **x**"])
    tokens = MD.parse(block + "\n\nafter")
    assert tokens[0].type == "fence" and "<iframe" in tokens[0].content
    assert "**x**" in tokens[0].content


# -- the console's text functions put outside values through it ------------------------------


def test_cycle_text_shows_an_estop_reason_and_ack_details_as_text() -> None:
    step = fake(name="pregrasp", ok=False, ms=12.0, detail="rejected: " + HOSTILE)
    report = fake(ok=False, reason=f"e-stop (peer<b>: {HOSTILE})")
    valves = fake(cups={"0": {"on": True, "vacuum_kpa": -60.0, "part_present": True}})
    gripper = fake(valve_channels=(3,), n_cups=1)
    text = cycle_text([step], report, False, valves, gripper)
    html = MD.render(text)
    assert "<iframe" not in html and "<img" not in html and "<style" not in html
    assert "&lt;iframe" in html and "e-stop (peer&lt;b&gt;:" in html
    assert html.count("<table>") == 2  # the step table and the cup table stay tables


def test_stage_names_reasons_and_recovery_records_are_text() -> None:
    stage = fake(
        name="<img src=x>", count_in=5, count_out=0, ms=1.0, detail={"removed": {HOSTILE: 5}}
    )
    result = fake(kind="none", trace=[stage], total_ms=1.0, reason=HOSTILE)
    result.stage = lambda name: stage
    for text in (stage_table(result), why_no_multi_text(result, PlannerConfig())):
        html = MD.render(text)
        assert "<img" not in html and "<iframe" not in html and "&lt;iframe" in html
    rec = Recovery("c-1", "p-1", HOSTILE, (1,), (HOSTILE,), "msg")
    for text in (
        recovery_text(rec),
        status_line(HOSTILE, {}, ControlState(None, ()), "manual", False, (), rec),
    ):
        html = MD.render(text)
        assert "<iframe" not in html and "&lt;iframe" in html


def test_an_unreachable_reason_is_text() -> None:
    g = fake(
        scores=(0.1, 0.2, 0.3),
        valve_channels=(0,),
        active=[True],
        kind="<b>multi</b>",
        n_objects=1,
        score=0.6,
        approach_error_deg=1.0,
    )
    sel = fake(index=0, count=1, grasp=g, reach=fake(reachable=False, reason=HOSTILE))
    html = MD.render(selection_text(sel))
    assert "<iframe" not in html and "<b>multi" not in html and "&lt;b&gt;multi" in html


def test_a_planner_workers_id_is_text() -> None:
    from console.app_drawing import _planned_by

    html = MD.render(_planned_by(fake(artifacts=fake(worker=HOSTILE))))
    assert "<iframe" not in html and "&lt;iframe" in html
