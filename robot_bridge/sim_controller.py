"""What both simulated controllers share (:mod:`robot_bridge.sim_arm`,
:mod:`robot_bridge.sim_valve`): their own client session, a state publisher, the e-stop
subscription, the command server, the liveliness token, the bridge's dead-man and a publishing
loop."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

from robot_bridge.cell_config import CellConfig
from robot_bridge.controller import CommandServer, Faults
from robot_bridge.keys import Keys
from robot_bridge.messages import Ack, EStop, Message, decode_sample
from robot_bridge.reachability import Reachability
from robot_bridge.zenoh_session import open_session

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
        self.session = open_session(cell.zenoh, "client")
        self.pub = self.session.declare_publisher(self.state_key)
        self.subs = [
            self.session.declare_subscriber(k, cb)
            for k, cb in {
                Keys(cell.name).estop: self.decoded(EStop, self._on_estop),
                **(extra_subscriptions or {}),
            }.items()
        ]
        self.server = CommandServer(
            self.session, cmd_key, kind, execute, self.faults, **server_options
        )
        self.token = self.session.liveliness().declare_token(Keys(cell.name).alive(self.who))
        # The bridge's dead-man: when its token goes (its process died or closed), act alone.
        self.bridge_seen = False
        self.bridge_lost_events: list[float] = []
        self.subs.append(
            self.session.liveliness().declare_subscriber(
                Keys(cell.name).alive("bridge"), self._on_bridge_alive, history=True
            )
        )
        self._ticker = threading.Thread(
            target=self._publish_loop, name=f"sim {self.who}", daemon=True
        )
        self._ticker.start()

    def _on_bridge_alive(self, sample: Any) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self.bridge_seen = True
        elif self.bridge_seen:
            self.bridge_seen = False
            self.bridge_lost_events.append(time.time())
            self.on_bridge_lost()

    def on_bridge_lost(self) -> None:
        """What this controller does alone when the bridge disappears."""
        raise NotImplementedError

    @staticmethod
    def decoded(kind: type[M], handler: Callable[[M], None]) -> Callable[[Any], None]:
        """A subscriber callback that hands ``handler`` each sample decoded as ``kind``
        (:func:`robot_bridge.messages.decode_sample`: a malformed one is dropped)."""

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
