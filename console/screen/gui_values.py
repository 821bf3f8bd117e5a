"""What a browser sends, checked on the server before it is used.

viser takes any value a websocket message carries for a widget: the dropdown's options, a
slider's range and a number input's step are only what the page offers. A hostile client can
send ``/etc/passwd`` for the scene, ``nan`` for a slider or ``1e308`` for the grasp number.
Every handler reads its widget through one of these functions, against the console's own list
or range (never the widget's, which a client could have changed), and a refusal names what was
sent and what is allowed. :class:`GuiValueError` is a :class:`~planner.errors.MulticupError`,
so the console shows it as a notification like any other refusal.
"""

from __future__ import annotations

from collections.abc import Sequence

from planner.errors import MulticupError, as_finite_float


class GuiValueError(MulticupError, ValueError):
    """A browser sent a value its widget does not offer."""


def _shown(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:79] + "\u2026"


def choice(what: str, value: object, allowed: Sequence[str]) -> str:
    """``value`` if it is one of ``allowed``, else :class:`GuiValueError`."""
    if isinstance(value, str) and value in allowed:
        return value
    listed = ", ".join(allowed) if len(allowed) <= 12 else ", ".join(allowed[:12]) + ", ..."
    raise GuiValueError(f"{what}: found {_shown(value)}, expected one of {listed}")


def number(what: str, value: object, lo: float, hi: float) -> float:
    """``value`` as a finite float in [``lo``, ``hi``], else :class:`GuiValueError`."""
    f = as_finite_float(value)
    if f is None or not lo <= f <= hi:
        raise GuiValueError(f"{what}: found {_shown(value)}, expected a number in [{lo:g}, {hi:g}]")
    return f


def whole(what: str, value: object, lo: int, hi: int) -> int:
    """``value`` as an int in [``lo``, ``hi``] (a float only if it is whole), else
    :class:`GuiValueError`."""
    f = as_finite_float(value)
    if f is None or not lo <= f <= hi or not float(f).is_integer():
        raise GuiValueError(
            f"{what}: found {_shown(value)}, expected a whole number in [{lo}, {hi}]"
        )
    return int(f)


def flag(what: str, value: object) -> bool:
    """``value`` if it is a bool, else :class:`GuiValueError`."""
    if isinstance(value, bool):
        return value
    raise GuiValueError(f"{what}: found {_shown(value)}, expected true or false")


__all__ = ["GuiValueError", "choice", "flag", "number", "whole"]
