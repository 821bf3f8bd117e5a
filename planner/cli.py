"""``multicup`` command line: ``multicup plan --scene ...``.

Exit codes: 0 a grasp was found, 1 none was found, 2 bad input, 3 an internal error.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

import numpy as np

from planner.config import PlannerConfig, load_config
from planner.errors import InputFileError, MulticupError
from planner.gripper import Gripper
from planner.io import load_scene
from planner.pipeline import plan
from planner.result import PlanResult
from planner.scene import Scene

BUILTIN_PREFIX = "builtin:"


def resolve_scene(source: str, affordance: str | None = None, cup_radius: float = 0.01) -> Scene:
    """A scene from ``builtin:NAME``, a Suction FCN folder or a ``.npz`` file; ``affordance``
    "analytic" replaces the scene's map by the depth-only estimate."""
    if source.startswith(BUILTIN_PREFIX):
        from planner.scenes import builtin_scene

        return builtin_scene(source[len(BUILTIN_PREFIX) :], affordance or "truth")
    scene = load_scene(source)
    if affordance == "analytic":
        from planner.affordance import analytic_affordance

        scene = scene.with_affordance(analytic_affordance(scene.depth, scene.K, cup_radius))
    elif affordance not in (None, "file", "truth"):
        raise InputFileError(f"--affordance: found {affordance!r}, expected file or analytic")
    return scene


def _fmt_vec(v: np.ndarray, digits: int = 4) -> str:
    return "[" + ", ".join(f"{x:.{digits}f}" for x in v) + "]"


def summary(result: PlanResult, scene: Scene, gripper: Gripper, config: PlannerConfig) -> str:
    """A readable report: the best grasp, its cups, the ranked list and the stage table."""
    h, w = scene.shape
    lines = [
        f"scene    {scene.name} ({w}x{h})   gripper {gripper.name} ({gripper.n_cups} cups, "
        f"r = {gripper.cup_radius * 1000:.0f} mm)   engine {config.engine}",
    ]
    best = result.best
    if best is None:
        lines.append("best     none")
    else:
        jd, jv, jo = best.scores
        lines += [
            f"best     {best.kind}-cup grasp, n_obj = {best.n_objects}, J = {best.score:.3f} "
            f"(J_d {jd:.3f}, J_v {jv:.3f}, J_o {jo:.3f})",
            f"  TCP      {_fmt_vec(best.position)} m (camera frame)",
            f"  approach {_fmt_vec(best.approach, 3)}  phi {best.angles_deg[0]:.0f}, theta "
            f"{best.angles_deg[1]:.0f}, gamma {best.angles_deg[2]:.0f} deg; "
            f"{best.approach_error_deg:.1f} deg off the surface normal",
        ]
        for i, (c, on) in enumerate(zip(best.cup_centers, best.active, strict=True)):
            lines.append(
                f"  cup {i:<2d}   {'ON ' if on else 'off'} valve {best.valve_channels[i]:<3d}"
                f" {_fmt_vec(c)} m"
            )
    if result.reason:
        lines.append(f"why      no multiple-cup grasp: {result.reason}")
    n = result.ranked.count if result.ranked is not None else 0
    lines.append(f"ranked   {n} grasp(s)")
    lines.append("")
    lines.append(f"{'stage':<14s} {'in':>12s} {'out':>9s} {'ms':>8s}  counts")
    for s in result.trace:
        lines.append(f"{s.name:<14s} {s.count_in:>12d} {s.count_out:>9d} {s.ms:>8.2f}  {s.unit}")
    lines.append(f"{'total':<14s} {'':>12s} {'':>9s} {result.total_ms:>8.2f}")
    return "\n".join(lines)


def _cmd_plan(args: argparse.Namespace) -> int:
    config = load_config(args.config) if args.config else PlannerConfig()
    if args.engine:
        config = config.with_(engine=args.engine)
    gripper = Gripper.load(args.gripper)
    scene = resolve_scene(args.scene, args.affordance, gripper.cup_radius)
    result = plan(scene, gripper, config)
    if args.json:
        out = result.to_dict(max_grasps=args.max_grasps)
        out["scene"] = {"name": scene.name, "shape": list(scene.shape)}
        out["gripper"] = gripper.to_dict()
        out["config"] = config.to_dict()
        print(json.dumps(out, indent=2))
    else:
        print(summary(result, scene, gripper, config))
    return 0 if result.best is not None else 1


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="plan a grasp on one scene and print it")
    p.add_argument(
        "--scene",
        required=True,
        help="Suction FCN folder, project .npz file, or builtin:NAME "
        "(bin, two_boxes, large_box, tilted_box, sphere)",
    )
    p.add_argument("--gripper", default="two_cup", help="preset name or gripper TOML file")
    p.add_argument("--config", help="planner config TOML file")
    p.add_argument("--engine", choices=["sparse", "dense"], help="override the config's engine")
    p.add_argument(
        "--affordance",
        choices=["file", "analytic"],
        help="use the scene's map (default) or the depth-only estimate",
    )
    p.add_argument("--json", action="store_true", help="print the full result as JSON")
    p.add_argument("--max-grasps", type=int, default=20, help="grasps listed in --json output")
    p.set_defaults(func=_cmd_plan)


def build_parser(
    extra: list[Callable[[argparse._SubParsersAction], None]] | None = None,
) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="multicup", description=__doc__)
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parsers(sub)
    for add in extra or []:
        add(sub)
    return parser


def run(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse and dispatch; MulticupError -> exit 2 with its message, never a traceback."""
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
        return code
    except MulticupError as exc:
        print(f"multicup: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        if args.debug:
            raise
        print(
            f"multicup: internal error: {type(exc).__name__}: {exc} (rerun with --debug "
            "for the traceback and report it)",
            file=sys.stderr,
        )
        return 3


def main(argv: Sequence[str] | None = None) -> int:
    return run(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
