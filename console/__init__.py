"""multicup operator console (viser): shows, asks, approves; owns no algorithm.

In layers (each imports only the ones above it in this list):

* ``access/``: who may steer (users, logins, control, the web and client guards);
* ``session/``: the operator session without viser (:class:`OperatorSession`, the plan on
  screen, the planner worker, scene loading, the live feed);
* ``screen/``: what is drawn (panels, the 3D layers, explanations, markup);
* ``app`` (:class:`~console.app.ConsoleApp`, over ``app_wiring``, ``app_drawing`` and
  ``app_names``), ``headless``; ``cli``: the ``multicup`` command.

``console.app.ConsoleApp`` is imported on first use, so that ``multicup plan`` starts without
viser. Module paths of the flat layout before these sub-packages still import for one release,
with a deprecation warning (:mod:`console._moved`).
"""

from __future__ import annotations

from typing import Any

from console import _moved
from console.access.control import ControlArbiter, ControlError, ControlState
from console.session.worker import PlanJob, PlanWorker

_moved.install()

__all__ = [
    "LOCAL",
    "ConsoleApp",
    "ControlArbiter",
    "ControlError",
    "ControlState",
    "Notice",
    "OperatorSession",
    "PlanJob",
    "PlanView",
    "PlanWorker",
    "Selection",
    "SessionListener",
    "session_name",
]

_SESSION_NAMES = {
    "LOCAL",
    "Notice",
    "OperatorSession",
    "PlanView",
    "Selection",
    "SessionListener",
    "session_name",
}


def __getattr__(name: str) -> Any:
    # The session pulls in the planner and the app pulls in viser: both only when asked for.
    if name in _SESSION_NAMES:
        from console.session import operator_session

        return getattr(operator_session, name)
    if name == "ConsoleApp":
        from console.app import ConsoleApp

        return ConsoleApp
    raise AttributeError(f"module 'console' has no attribute {name!r}")
