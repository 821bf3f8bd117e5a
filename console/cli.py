"""The ``multicup`` command: plan, sim-cell, audit (and console)."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from planner.cli import build_parser, run
from robot_bridge.cli import add_parsers as bridge_parsers


def console_parsers(sub: Any) -> None:
    # viser is imported only when the console runs, so plan and sim-cell start fast.
    from console.app import add_parsers

    add_parsers(sub)


def main(argv: Sequence[str] | None = None) -> int:
    return run(build_parser([bridge_parsers, console_parsers]), argv)


if __name__ == "__main__":
    sys.exit(main())
