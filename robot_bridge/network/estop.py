"""The e-stop's two keys and its quality of service.

Any identity of the cell may *trigger* an e-stop: an ``estop`` message with ``active`` true on
``multicup/<cell>/estop``. Only the bridge may *release* it: the same message with ``active``
false on ``multicup/<cell>/estop/release``, a key the router lets no other identity publish on
(:mod:`robot_bridge.network.cell_acl`). Access control cannot read payloads, hence two keys: on the
trigger key ``active`` false is ignored by the controllers and the bridge, and on the release
key ``active`` true still stops (a stop is never refused).

Both are published with the highest priority, ``express`` (sent at once, not batched) and
congestion control ``BLOCK`` (never dropped), so that an e-stop overtakes depth frames of
1-2 MB on the same link instead of queueing behind them or being dropped with them.
"""

from __future__ import annotations

from typing import Any

from robot_bridge.protocol.keys import Keys
from robot_bridge.protocol.messages import EStop


def estop_publisher(session: Any, key: str) -> Any:
    """A publisher on ``key`` with the e-stop's quality of service."""
    import zenoh

    return session.declare_publisher(
        key,
        priority=zenoh.Priority.REAL_TIME,
        express=True,
        congestion_control=zenoh.CongestionControl.BLOCK,
    )


def obeyed(keys: Keys, key_expr: Any, e: EStop) -> bool:
    """Whether ``e``, heard on ``key_expr``, is acted on: every trigger, and a release only on
    the release key."""
    return e.active or str(key_expr) == keys.estop_release
