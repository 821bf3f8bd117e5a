"""What both simulated controllers share (:mod:`robot_bridge.simcell.sim_arm`,
:mod:`robot_bridge.simcell.sim_valve`): their own client session (as their own identity), a state
publisher, the e-stop subscriptions (trigger and release, :mod:`robot_bridge.network.estop`), the
command server, the liveliness token, the bridge's dead-man, the bridge-token rule and a
publishing loop.

The bridge-token rule: a controller takes motion (the arm) or switches a cup on (the valves)
only while a bridge's liveliness token ``multicup/<cell>/alive/bridge`` is alive, so that
nothing moves unless a bridge, which watches the cycle and holds the dead-man, is there."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

from robot_bridge.cell_config import CellConfig
from robot_bridge.controllers.controller import CommandServer, Faults
from robot_bridge.network.zenoh_session import open_session
from robot_bridge.protocol.keys import Keys
from robot_bridge.protocol.messages import Ack, EStop, Message, decode_sample
from robot_bridge.reachability import Reachability

M = TypeVar("M", bound=Message)

STATE_HZ_MOVING = 50.0
STATE_HZ_IDLE = 5.0


class SimController:
    """What both simulated controllers share: their own client session, a state publisher,
    the e-stop subscription, the command server, the liveliness token and a publishing loop.
    Subclasses give ``state_json()`` and ``state_period()``."""

    who = ""
    state_key = ""

    def __init__(self, cell: CellConfig, reach: Reachability, faults: Faults | None) -> None:
        self.cell = cell
        self.keys = Keys(cell.name)
        self.reach = reach
        self.faults = faults or Faults()

    def _start(
        self,
        cmd_key: str,
        kind: type[Message],
        execute: Callable[[Any], Ack],
        extra_subscriptions: dict[str, Callable[[Any], None]] | None = None,
        **server_options: Any,
    ) -> None:
        """Come up: serve ``cmd_key`` (commands of ``kind`` run by ``execute``, the
        :class:`CommandServer` given ``server_options``), publish, subscribe, hold the token."""
        cell = self.cell
        self._closed = threading.Event()
        self.session = open_session(cell.zenoh, "client", identity=self.who)
        self.pub = self.session.declare_publisher(self.state_key)
        # Releases heard on the trigger key, ignored (only the bridge may release).
        self.ignored_releases = 0
        self.subs = [
            self.session.declare_subscriber(k, cb)
            for k, cb in {
                self.keys.estop: self.decoded(EStop, self._on_estop_trigger),
                self.keys.estop_release: self.decoded(EStop, self._on_estop),
                **(extra_subscriptions or {}),
            }.items()
        ]
        # The bridge is tracked before commands are served: none is taken without it.
        self._track_bridge()
        server_options.setdefault("record_window_s", cell.records.command_window_s)
        self.server = CommandServer(
            self.session, cmd_key, kind, execute, self.faults, **server_options
        )
        self.token = self.session.liveliness().declare_token(self.keys.alive(self.who))
        self._ticker = threading.Thread(
            target=self._publish_loop, name=f"sim {self.who}", daemon=True
        )
        self._ticker.start()

    def _track_bridge(self) -> None:
        """Follow the bridge's token: a liveliness subscriber (with the tokens already there)
        and a liveliness query now, in case the subscriber's history is late."""
        self.bridge_alive = False
        self.bridge_lost_events: list[float] = []
        self._bridge_events = 0
        self._bridge_lock = threading.Lock()
        self.subs.append(
            self.session.liveliness().declare_subscriber(
                self.keys.alive("bridge"), self._on_bridge_alive, history=True
            )
        )
        self._ask_bridge()

    def _ask_bridge(self, timeout_s: float = 1.0) -> bool:
        """Ask the router whether a bridge token is alive now; a yes counts unless the
        subscriber reported a change meanwhile (that report is newer)."""
        with self._bridge_lock:
            before = self._bridge_events
        try:
            replies = self.session.liveliness().get(self.keys.alive("bridge"), timeout=timeout_s)
            found = any(getattr(r, "ok", None) is not None for r in replies)
        except Exception:  # the session closed under us
            return False
        with self._bridge_lock:
            if found and self._bridge_events == before:
                self.bridge_alive = True
            return self.bridge_alive

    def _on_bridge_alive(self, sample: Any) -> None:
        import zenoh

        with self._bridge_lock:
            self._bridge_events += 1
            was, self.bridge_alive = self.bridge_alive, sample.kind == zenoh.SampleKind.PUT
        # The bridge's dead-man: when its token goes (its process died or closed), act alone.
        if was and not self.bridge_alive:
            self.bridge_lost_events.append(time.time())
            self.on_bridge_lost()

    def refused_without_bridge(self, cid: str | None, what: str, state: Any = None) -> Ack | None:
        """A ``rejected`` ack for ``what`` when no bridge token is alive now (the router is
        asked when the subscriber has not seen one: a bridge that just started), else None.
        Called from the command worker, never from Zenoh's callback thread (it may block up
        to 0.5 s)."""
        if self.bridge_alive or self._ask_bridge(0.5):
            return None
        why = (
            f"{what} refused: no bridge is alive (no {self.keys.alive('bridge')} liveliness "
            "token); a controller acts only while a bridge runs the cell"
        )
        return Ack(cid, False, "rejected", why, state)

    def _on_estop_trigger(self, e: EStop) -> None:
        if e.active:
            self._on_estop(e)
        else:  # a release is obeyed on the release key only, which only the bridge may use
            self.ignored_releases += 1

    def on_bridge_lost(self) -> None:
        """What this controller does alone when the bridge disappears."""
        raise NotImplementedError

    @staticmethod
    def decoded(kind: type[M], handler: Callable[[M], None]) -> Callable[[Any], None]:
        """A subscriber callback that hands ``handler`` each sample decoded as ``kind``
        (:func:`robot_bridge.protocol.messages.decode_sample`: a malformed one is dropped)."""

        def on_sample(sample: Any) -> None:
            msg = decode_sample(sample, kind)
            if msg is not None:
                handler(msg)

        return on_sample

    def _on_estop(self, e: EStop) -> None:
        raise NotImplementedError

    def state_json(self) -> str:
        raise NotImplementedError

    def state_period(self) -> float:
        raise NotImplementedError

    def _publish_loop(self) -> None:
        while not self._closed.is_set():
            try:
                self.pub.put(self.state_json())
            except Exception:  # the session closed under us
                return
            self._closed.wait(self.state_period())

    def die(self) -> None:
        """Vanish as a crashed process would: no more replies, token and session gone."""
        self._closed.set()
        self.server.close()
        try:
            self.session.close()
        except Exception:
            pass

    def close(self) -> None:
        if not self._closed.is_set():
            self.die()
