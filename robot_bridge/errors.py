"""Bridge errors: part of the one multicup hierarchy rooted in :class:`planner.MulticupError`."""

from __future__ import annotations

from planner.errors import ConfigError, MulticupError


class BridgeError(MulticupError):
    """The robot bridge could not do what was asked (no controller, timeout, ...)."""


class CellConfigError(ConfigError):
    """A cell configuration value is missing, of the wrong type or out of range."""


class MessageError(MulticupError, ValueError):
    """A message is malformed, of an unknown version or type, or out of range."""


class ApprovalError(BridgeError):
    """A command was asked for without an approval record (or with a spent one)."""


class CycleStoppedError(Exception):
    """Ends a pick sequence early; the message is the report's reason. Raised by the cycle's
    steps and commands and caught by its loop (:mod:`robot_bridge.cycle.pick_sequence`), which
    ends the cycle in the safe state: a caller of the bridge never sees it."""
