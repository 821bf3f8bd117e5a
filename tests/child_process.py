"""Child processes for tests that kill them (the dead-man, the cell process)."""

from __future__ import annotations

import os
import subprocess


def spawn(args: list[str], **env: str) -> subprocess.Popen[str]:
    """Start ``args`` with ``env`` added to this environment; its stdout and stderr are one
    unbuffered text pipe, to read line by line as it goes."""
    return subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, **env, "PYTHONUNBUFFERED": "1"},
    )
