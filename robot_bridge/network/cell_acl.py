"""The cell router's access control: deny by default, and for each identity only the rights its
component needs, as Zenoh 1.10's ``access_control`` configuration.

:data:`RIGHTS` is the table (docs/security-cell.md shows it): who may do what on which keys
below ``multicup/<cell>/``. Each action stands for the Zenoh messages and directions the router
filters, as measured with Zenoh 1.10.2 (client sessions, checked at the router):

* ``publish``: ``put`` from the publisher, and the subscribers' declarations sent to it (a
  client sends a publication only where it knows of a subscriber);
* ``subscribe``: the subscription's declaration from the reader, and ``put`` sent to it;
* ``query``: ``query`` from the asker, and ``reply`` sent back to it;
* ``serve``: the queryable's declaration, ``query`` sent to it, and its ``reply``;
* ``token``: a liveliness token's declaration;
* ``watch``: a liveliness subscriber's declaration and liveliness queries from the watcher,
  and the tokens sent to it (this last is what decides what it sees: the router answered a
  liveliness query without checking ``liveliness_query``).

A rule covers a message only when its key expression *includes* the message's: a subscription
on ``multicup/cell1/**`` matches no rule here and is refused.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

Action = Literal["publish", "subscribe", "query", "serve", "token", "watch"]

ACTIONS: dict[str, tuple[tuple[tuple[str, ...], str], ...]] = {
    "publish": ((("put",), "ingress"), (("declare_subscriber",), "egress")),
    "subscribe": ((("declare_subscriber",), "ingress"), (("put",), "egress")),
    "query": ((("query",), "ingress"), (("reply",), "egress")),
    "serve": ((("declare_queryable", "reply"), "ingress"), (("query",), "egress")),
    "token": ((("liveliness_token",), "ingress"),),
    "watch": (
        (("declare_liveliness_subscriber", "liveliness_query"), "ingress"),
        (("liveliness_token",), "egress"),
    ),
}
"""Each action as (Zenoh messages, flow) pairs of the router's view of the identity's session."""

ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)

CLIENTS = ("bridge", "arm", "valve", "camera", "planner", "console")
"""The identities that connect as Zenoh clients; ``router`` is the cell router's own."""

ROUTER_RULE = "router: every message"
"""The id (before its flow) of the rules that give a router everything on the cells' keys."""


@dataclass(frozen=True)
class Right:
    """One row of the ACL table: ``who`` may ``action`` on ``tails`` (below
    ``multicup/<cell>/``)."""

    who: tuple[str, ...]
    action: Action
    tails: tuple[str, ...]
    why: str


RIGHTS: tuple[Right, ...] = (
    Right(("bridge",), "query", ("arm/cmd", "valve/cmd"), "commands go through the bridge"),
    Right(("arm",), "serve", ("arm/cmd",), "only the arm answers arm commands"),
    Right(("valve",), "serve", ("valve/cmd",), "only the valve block answers valve commands"),
    Right(("arm",), "publish", ("arm/state",), "the arm's state"),
    Right(("valve",), "publish", ("valve/state",), "the cups' state"),
    Right(("arm",), "token", ("alive/arm",), "the arm is up"),
    Right(("valve",), "token", ("alive/valve",), "the valve block is up"),
    Right(("bridge",), "token", ("alive/bridge",), "the controllers' dead-man"),
    Right(("camera",), "publish", ("camera/depth", "camera/info"), "frames and frame notes"),
    Right(("planner",), "serve", ("planner/plan", "planner/plan/*"), "plan requests"),
    Right(("planner",), "token", ("alive/planner/*",), "a planner worker is up"),
    Right(CLIENTS, "publish", ("estop",), "anyone may stop the cell"),
    Right(("bridge",), "publish", ("estop/release",), "only the bridge releases an e-stop"),
    Right(
        ("bridge",),
        "subscribe",
        ("arm/state", "valve/state", "estop", "estop/release", "camera/info", "camera/depth"),
        "what the bridge follows (frames: whether a plan's frame may be approved)",
    ),
    Right(("bridge",), "watch", ("alive/*",), "controllers' tokens"),
    Right(("arm", "valve"), "subscribe", ("estop", "estop/release"), "e-stops"),
    Right(("arm", "valve"), "watch", ("alive/bridge",), "the bridge's token (dead-man)"),
    Right(("valve",), "subscribe", ("arm/state",), "cup positions follow the arm"),
    Right(("planner",), "subscribe", ("camera/depth",), "frames to plan on"),
    Right(("planner",), "watch", ("alive/planner/*",), "take over a dead worker's claim"),
    Right(("console",), "subscribe", ("camera/depth", "camera/info"), "the live view"),
    Right(("console",), "query", ("planner/plan", "planner/plan/*"), "plans from the service"),
    Right(("console",), "watch", ("alive/planner/*",), "spread requests over live workers"),
)


def cell_acl(cells: Sequence[str]) -> dict[str, Any]:
    """The ``access_control`` configuration of a router serving ``cells`` (cell names): deny by
    default, :data:`RIGHTS` for each cell, and everything on ``multicup/<cell>/**`` for the
    ``router`` identity (another cell router connecting to this one, which filters its own
    clients)."""
    if not cells:
        raise ValueError("cell acl: no cell names given, expected at least one")
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for k, right in enumerate(RIGHTS):
        ids = []
        for messages, flow in ACTIONS[right.action]:
            rid = f"{k:02d} {right.action} {' '.join(right.tails)} ({flow})"
            keys = [f"multicup/{c}/{t}" for c in cells for t in right.tails]
            rules.append(_rule(rid, messages, flow, keys))
            ids.append(rid)
        policies.append({"rules": ids, "subjects": list(right.who)})
    router_ids = [ROUTER_RULE + f" ({flow})" for flow in ("ingress", "egress")]
    for rid, flow in zip(router_ids, ("ingress", "egress"), strict=True):
        rules.append(_rule(rid, ALL_MESSAGES, flow, [f"multicup/{c}/**" for c in cells]))
    policies.append({"rules": router_ids, "subjects": ["router"]})
    subjects = [{"id": who, "usernames": [who]} for who in (*CLIENTS, "router")]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def trusting_routers(acl: dict[str, Any], zids: Iterable[str]) -> dict[str, Any]:
    """``acl`` with the router rights also given to the routers ``zids`` (Zenoh ids) this router
    connects to: user/password authentication identifies only the side that connects, so the
    router connected to is known here by its id, not by a user name."""
    zids = [str(z) for z in zids]
    if not zids:
        return acl
    router_ids = [r["id"] for r in acl["rules"] if str(r["id"]).startswith(ROUTER_RULE)]
    return {
        **acl,
        "subjects": [*acl["subjects"], {"id": "trusted routers", "zids": zids}],
        "policies": [*acl["policies"], {"rules": router_ids, "subjects": ["trusted routers"]}],
    }


def acl_cells(acl: dict[str, Any]) -> set[str]:
    """The cell names an ACL's rules name (``multicup/<cell>/...``)."""
    out = set()
    for r in acl.get("rules") or []:
        for k in r.get("key_exprs") or []:
            parts = str(k).split("/")
            if len(parts) > 2 and parts[0] == "multicup":
                out.add(parts[1])
    return out


def _rule(rid: str, messages: Sequence[str], flow: str, keys: list[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": keys,
    }
