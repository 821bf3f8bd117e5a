"""Text the console shows: the stage table, the ranked list and "why no multiple-cup grasp".

A plan may come from the planner service (another process, over Zenoh): its stage names, the
reasons counted in a stage's detail, the kind and the reason text are outside strings and go
through :func:`console.screen.markup.inert`; counts are formatted as numbers.
"""

from __future__ import annotations

import numbers
import warnings

from console.screen.markup import inert
from planner import PlanResult
from planner.config import PlannerConfig

HINTS = {
    "points": "lower the affordance threshold, or check the affordance map and the depth image",
    "voxel grid": "enlarge the voxel size or lower min_points_per_voxel (few points per cell)",
    "orientations": "the affordable surfaces are steeper than theta_max; raise theta_max",
    "convolution": "no pose puts min_cups cups on occupied cells: the affordable regions are "
    "smaller or further apart than the cup spacing",
    "normal check": "kernel hits exist, but the surface under some cup is tilted more than "
    "normal_tol from the approach (red in the 3D view); try the relax mode or a "
    "larger normal_tol",
    "contact": "the candidates pass the normal check, but the observed surface under their cups "
    "would not seal (a lip over an edge or on a second object, too tilted or curved "
    "for the lip), their contacts differ by more than the cups' stroke, or a cup's "
    "body would hit a wall or a neighbour; check contact_min_coverage, "
    "contact_max_tilt_deg, contact_min_seal, cylinder_height/margin or the gripper's stroke",
    "fallback contact": "no goal point of the single-cup fallback seals with a clear cylinder; "
    "check the affordance map near walls and neighbours, or cylinder_height",
}


def _count(value: object) -> str:
    """A count as ``1,234``; anything else (a malformed remote detail) as inert text."""
    return f"{value:,}" if isinstance(value, numbers.Integral) else inert(value)


def _removed(stage_detail: dict[str, object]) -> str:
    """The contact stages' removals as 'N reason, ...' (empty for other stages)."""
    removed = stage_detail.get("removed")
    if not isinstance(removed, dict) or not removed:
        return ""
    return ", ".join(f"{_count(v)} {inert(k)}" for k, v in removed.items())


def stage_table(result: PlanResult) -> str:
    """The trace as a markdown table; the last column names what a filter removed and why."""
    rows = ["| stage | in | out | ms | removed |", "| --- | ---: | ---: | ---: | --- |"]
    for s in result.trace:
        d = s.detail
        why = _removed(d)
        if s.name == "normal check":
            why = (
                f"{_count(d.get('dropped_no_contact', 0))} no contact, "
                f"{_count(d.get('dropped_normal', 0))} normal off"
            )
        off = d.get("cups_switched_off")
        if isinstance(off, dict) and off:
            why += "; cups off: " + ", ".join(f"{_count(v)} {inert(k)}" for k, v in off.items())
        rows.append(f"| {inert(s.name)} | {s.count_in:,} | {s.count_out:,} | {s.ms:.1f} | {why} |")
    rows.append(f"| **total** | | | **{result.total_ms:.1f}** | |")
    return "\n".join(rows)


def why_no_multi_text(result: PlanResult, config: PlannerConfig) -> str:
    """The console's *Why* text (markdown, every outside string inert): where the candidates
    ran out and what was dropped there; empty for a multiple-cup grasp. The planner's own
    one-line reason is :attr:`PlanResult.reason`."""
    if result.kind == "multi":
        return ""
    names = [s.name for s in result.trace]
    stage = next((s for s in result.trace if s.count_out == 0 and s.name in HINTS), None)
    if stage is None and "normal check" in names:
        stage = result.stage("normal check")
    lines = ["**No multiple-cup grasp.**", "", inert(result.reason or ""), ""]
    if stage is not None:
        lines.append(
            f"Candidates ran out at **{inert(stage.name)}** "
            f"({stage.count_in:,} in, {stage.count_out:,} out)."
        )
        d = stage.detail
        if stage.name == "normal check":
            lines.append(
                f"Dropped: {_count(d.get('dropped_no_contact', 0))} with a cup off the "
                f"affordable surface, {_count(d.get('dropped_normal', 0))} with a normal more "
                f"than {config.normal_tol_deg:g} deg off the approach."
            )
        elif _removed(d):
            lines.append(f"Removed: {_removed(d)}.")
            if d.get("not_examined"):
                lines.append(
                    f"{_count(d['not_examined'])} lower-ranked candidates were not examined "
                    f"(contact_max_candidates = {config.contact_max_candidates:,})."
                )
        lines.append(f"Try: {HINTS.get(stage.name, '')}.")
    if result.kind == "single":
        lines.append("")
        if "fallback contact" in names:
            lines.append(
                "Falling back to a **single cup** on the highest-affordance point whose cup "
                "seals with a clear cylinder (contact stage)."
            )
        else:
            lines.append("Falling back to a **single cup** on the highest-affordance point.")
    elif "fallback contact" in names and result.stage("fallback contact").count_out == 0:
        fb = result.stage("fallback contact")
        lines.append("")
        lines.append(
            f"The single-cup fallback tried {fb.count_in:,} goal points; none seals with a "
            f"clear cylinder ({_removed(fb.detail) or 'no goal'}). "
            f"Try: {HINTS['fallback contact']}."
        )
    return "\n".join(lines)


def ranked_table(
    result: PlanResult, selected: int, limit: int = 10, reach_notes: dict[int, str] | None = None
) -> str:
    if result.ranked is None or result.ranked.count == 0:
        return "_no grasps_"
    rk = result.ranked
    rows = [
        "| # | kind | n_obj | J | J_d | J_v | J_o | cups | reach |",
        "| ---: | --- | ---: | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    first = max(0, min(selected - limit // 2, rk.count - limit))
    for i in range(first, min(rk.count, first + limit)):
        s = rk.scores[i]
        cups = ",".join(str(c) for c in range(rk.active.shape[1]) if rk.active[i, c])
        num = f"**{i + 1}**" if i == selected else str(i + 1)
        note = (reach_notes or {}).get(i, "")
        rows.append(
            f"| {num} | {inert(rk.kind)} | {int(rk.n_objects[i])} | {s.sum():.3f} | "
            f"{s[0]:.3f} | {s[1]:.3f} | {s[2]:.3f} | {cups} | {note} |"
        )
    rows.append(f"\n{rk.count:,} grasps in all")
    return "\n".join(rows)


def why_no_multi(result: PlanResult, config: PlannerConfig) -> str:
    """Deprecated name of :func:`why_no_multi_text` (kept for one release)."""
    warnings.warn(
        "console.screen.explain.why_no_multi is now why_no_multi_text",
        DeprecationWarning,
        stacklevel=2,
    )
    return why_no_multi_text(result, config)
