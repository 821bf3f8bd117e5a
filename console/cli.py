"""The ``multicup`` command: plan, sim-cell, audit (and console)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from planner.cli import build_parser, run
from robot_bridge.cli import add_parsers as bridge_parsers


def main(argv: Sequence[str] | None = None) -> int:
    return run(build_parser([bridge_parsers]), argv)


if __name__ == "__main__":
    sys.exit(main())
