"""The client side of the planner service (:mod:`robot_bridge.service.planner_service`): ask the
cell's workers for plans, spread over the live ones (their liveliness tokens), retrying on a
timeout with the same request id so that none is planned twice."""

from __future__ import annotations

import threading
from typing import Any

from planner import strict_json
from robot_bridge.errors import BridgeError
from robot_bridge.protocol.keys import Keys
from robot_bridge.protocol.messages import new_id
from robot_bridge.protocol.plan_messages import PlanRequest
from robot_bridge.sqlite_store import undeclare_all

__all__ = ["PlannerClient"]


class PlannerClient:
    """Ask the cell's planner service for plans, retrying on a timeout with the same id."""

    def __init__(self, session: Any, cell: str, balance: bool = True) -> None:
        self.session = session
        self.keys = Keys(cell)
        self.balance = balance
        self._next = 0
        # The live workers as Zenoh's liveliness reports them (tokens appearing and going),
        # so that a request does not first ask the routers who is alive (0.4 ms a plan).
        self._prefix = self.keys.alive_planner("")
        self._live: set[str] = set()
        self._live_lock = threading.Lock()
        self._live_sub = session.liveliness().declare_subscriber(
            self.keys.alive_planner("*"), self._on_alive, history=True
        )

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        name = str(sample.key_expr)[len(self._prefix) :]
        with self._live_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(name)
            else:
                self._live.discard(name)

    def workers(self, timeout: float = 0.3) -> list[str]:
        """The names of the live workers (their liveliness tokens), sorted. When none has
        been reported yet (just after start), the routers are asked, for up to ``timeout``
        seconds."""
        with self._live_lock:
            names = set(self._live)
        if names:
            return sorted(names)
        for r in self.session.liveliness().get(self.keys.alive_planner("*"), timeout=timeout):
            ok = getattr(r, "ok", None)
            if ok is not None:
                names.add(str(ok.key_expr)[len(self._prefix) :])
        return sorted(names)

    def close(self) -> None:
        """Stop following the workers' liveliness (the session stays open)."""
        undeclare_all([self._live_sub])

    def _key(self, live: list[str]) -> str:
        if not (self.balance and live):
            return self.keys.planner_plan
        self._next += 1
        return f"{self.keys.planner_plan}/{live[self._next % len(live)]}"

    def plan(
        self,
        frame_id: str = "latest",
        gripper: str = "two_cup",
        config: dict[str, Any] | None = None,
        frame: bytes | None = None,
        timeout: float = 5.0,
        retries: int = 2,
        request_id: str | None = None,
        max_grasps: int = 20,
        require_workers: bool = False,
    ) -> dict[str, Any]:
        """The ``plan_reply`` dict; raises :class:`BridgeError` when no worker answered after
        ``retries`` retries (each with the same request id, so none is planned twice), and at
        once with ``require_workers`` when no worker's liveliness token is there."""
        req = PlanRequest(request_id or new_id(), frame_id, gripper, config or {}, max_grasps)
        payload = req.to_json()
        live = self.workers() if self.balance or require_workers else []
        if require_workers and not live:
            cell = self.keys.cell
            raise BridgeError(
                f"planner service: no planner worker is alive for cell {cell!r} (no "
                f"{self.keys.alive_planner('*')} token); start one with `multicup planner "
                f"serve --cell {cell}`"
            )
        for _ in range(retries + 1):
            kwargs: dict[str, Any] = {"payload": payload, "timeout": timeout}
            if frame is not None:
                kwargs["attachment"] = frame
            # A retry goes to the next live worker: a dead one's claim is taken over there.
            for reply in self.session.get(self._key(live), **kwargs):
                ok = getattr(reply, "ok", None)
                if ok is None:
                    continue
                try:
                    out: dict[str, Any] = strict_json.loads(ok.payload.to_bytes())
                except ValueError:
                    continue
                if out.get("id") in (req.id, None):
                    return out
            live = self.workers() if self.balance else []
        raise BridgeError(
            f"planner service: no worker answered request {req.id} on {self.keys.planner_plan} "
            f"within {retries + 1} x {timeout:.1f} s; is `multicup planner serve` running?"
        )
