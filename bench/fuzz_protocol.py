"""Fuzz the controller protocol over loopback Zenoh against a simulated cell.

Sends ``--count`` generated hostile messages (type confusions, huge integers, deep nesting,
oversized payloads, bad Unicode, random bytes, semantic mutations and truncations of valid
commands) to the arm and valve command keys, then valid commands with replays (at once, while
the original still runs, and after a restart of the cell), and counts:

* answered: exactly one reply that decodes as a strict ``ack``;
* unanswered: no reply, an error reply, an undecodable reply, or more than one;
* wrongly accepted: a hostile message answered other than ``ok false, status rejected``, or
  one that reached the controller's ``execute``;
* duplicate executions: a command id executed more than once (replays included);
* replays not marked: a replay answered without ``duplicate`` true.

Exits 1 when any but the first is non-zero. The cell runs on a free 127.0.0.1 port with
``MULTICUP_STATE_DIR`` in a temporary folder, so the command records start empty.

Run: ``.venv/bin/python bench/fuzz_protocol.py [--count 2000] [--seed 0]``. Not part of the tests.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

from planner.sim.builtin import builtin_scene
from robot_bridge.cell_config import CellConfig
from robot_bridge.controllers.controller import CommandServer
from robot_bridge.errors import MessageError
from robot_bridge.network.liveliness import wait_alive
from robot_bridge.network.zenoh_session import free_loopback_port, open_session
from robot_bridge.protocol.keys import Keys
from robot_bridge.protocol.messages import (
    MAX_MESSAGE_BYTES,
    Ack,
    ArmCommand,
    ValveCommand,
    decode,
    new_id,
)
from robot_bridge.sim import SimCell

Payload = bytes | str


@dataclass
class Tally:
    """What happened to the messages sent (see the module docstring)."""

    sent: int = 0
    by_kind: Counter[str] = field(default_factory=Counter)
    """Messages sent, per kind of hostility."""
    answered: int = 0
    unanswered: int = 0
    """No reply, an error reply, an undecodable reply, or more than one."""
    wrongly_accepted: int = 0
    """Hostile messages answered other than ok false, rejected, or executed."""
    duplicate_executions: int = 0
    """Executions of a command id beyond its first (replays included)."""
    unmarked_replays: int = 0
    """Replays answered without ``duplicate`` true."""
    examples: list[str] = field(default_factory=list)

    def problem(self, what: str, payload: Payload) -> None:
        if len(self.examples) < 10:
            self.examples.append(f"{what}: {payload[:100]!r}")

    def reply(self, kind: str, ack: Ack | None, payload: Payload, unanswered: str) -> None:
        """One send of ``kind`` and its ack (None: no single strict ack), counted; a send
        left unanswered is a problem named ``unanswered``."""
        self.sent += 1
        self.by_kind[kind] += 1
        if ack is None:
            self.unanswered += 1
            self.problem(unanswered, payload)
        else:
            self.answered += 1


class Executions:
    """Counts calls of each controller's ``execute`` per command id (wraps the servers)."""

    def __init__(self) -> None:
        self.count: Counter[str] = Counter()

    def wrap(self, server: CommandServer) -> None:
        real = server.execute

        def counted(msg: Any) -> Ack:
            self.count[msg.id] += 1
            return real(msg)

        server.execute = counted


# -- hostile message generators: each returns a payload that must be rejected -----------------


def _valid(cell: CellConfig, kind: str) -> dict[str, Any]:
    if kind == "arm":
        q = [float(v) for v in cell.home_q]
        return json.loads(ArmCommand(new_id(), "p", "s", "fuzz", "pregrasp", q, 0.1).to_json())
    return json.loads(ValveCommand(new_id(), "p", "s", "fuzz", {"0": "on"}).to_json())


# Wrong for every field of either command (``{}`` is a valid ``cups``: not used there).
_NEVER_VALID: list[Any] = [True, False, None, "", "x" * 201, [], [[[]]], 10**30, -(10**30)]


def type_confusion(rng: random.Random, d: dict[str, Any]) -> Payload:
    return json.dumps({**d, rng.choice(sorted(d)): rng.choice(_NEVER_VALID)})


def huge_int(rng: random.Random, d: dict[str, Any]) -> Payload:
    digits = rng.choice([13, 20, 309, 400, 1000, 4000, 4300, 5000])
    big = "9" * digits if rng.random() < 0.8 else "-" + "9" * digits
    # Only fields the command reads (an extra field is ignored, so it would not be hostile).
    fields = ["v", "ts", "id"] + (
        ["q", "duration_s", "q0"] if d["type"] == "arm_cmd" else ["cups", "cup"]
    )
    target = rng.choice(fields)
    body = json.dumps({k: v for k, v in d.items() if k != target.rstrip("0")})[:-1]
    if target == "q0":
        return body + ', "q": [' + big + ", 0, 0, 0, 0, 0]}"
    if target == "cup":
        return body + ', "cups": {"' + big.lstrip("-") + '": "on"}}'
    return body + f', "{target}": {big}}}'


def deep_nesting(rng: random.Random, d: dict[str, Any]) -> Payload:
    depth = rng.choice([33, 40, 100, 1000, 10_000, 100_000])
    inner = "[" * depth + "]" * depth if rng.random() < 0.5 else '{"a":' * depth + "1" + "}" * depth
    if rng.random() < 0.5:
        return inner
    return json.dumps(d)[:-1] + ', "extra": ' + inner + "}"


def huge_payload(rng: random.Random, d: dict[str, Any]) -> Payload:
    # Mostly just past the limit; a few of 10 MB (they take a while to send).
    size = rng.choice([MAX_MESSAGE_BYTES + 1, 100_000, 1_000_000] * 5 + [10_000_000])
    how = rng.randrange(3)
    if how == 0:
        return "[" * size
    if how == 1:
        return json.dumps({**d, "pad": "x" * size})
    return b"\x00" * size


def bad_unicode(rng: random.Random, d: dict[str, Any]) -> Payload:
    raw = json.dumps(d).encode()
    how = rng.randrange(5)
    if how == 0:  # bytes that are not UTF-8 anywhere in the message
        i = rng.randrange(len(raw))
        return raw[:i] + rng.choice([b"\xff", b"\xc0\xaf", b"\xed\xa0\x80", b"\xf8\x88"]) + raw[i:]
    if how == 1:
        return json.dumps(d).encode(rng.choice(["utf-16", "utf-32", "utf-16-be"]))
    if how == 2:  # an escaped lone surrogate in a text field
        key = rng.choice(["id", "plan_id", "scene_id", "session"])
        return json.dumps({**d, key: "ok" + rng.choice(["\ud800", "\udfff", "\udbff"])})
    if how == 3:  # control characters in an id
        return json.dumps({**d, "id": "id" + chr(rng.randrange(0, 32))})
    # A cup index in some other script's digits.
    digit = rng.choice(["²", "\u0661", "\u06f1", "\u0967", "\uff11", "𝟏", "①"])
    return json.dumps({**d, "type": "valve_cmd", "cups": {digit: "on"}})


def random_bytes(rng: random.Random, d: dict[str, Any]) -> Payload:
    return rng.randbytes(rng.choice([0, 1, 7, 64, 1000, 60_000]))


def mutation(rng: random.Random, d: dict[str, Any]) -> Payload:
    """A valid command made invalid in one meaningful way."""
    d = dict(d)
    arm = d["type"] == "arm_cmd"
    how = rng.randrange(12)
    if how == 0:
        return json.dumps(d)[: rng.randrange(1, len(json.dumps(d)))]  # any strict prefix
    if how == 1:
        d["v"] = rng.choice([0, 2, -1, 1.0, True, "1", [1], 1 + 1e-9])
    elif how == 2:
        d["type"] = rng.choice(["ack", "estop", "arm_state", "valve_state", "ARM_CMD", "x"])
        if d["type"] == "ack":
            d["ok"], d["status"] = True, "done"
    elif how == 3:
        d.pop(rng.choice(["v", "type", "id", "plan_id", "scene_id", "session"]))
    elif how == 4:
        d["ts"] = rng.choice([-1.0, 0.0, 1e8, 1e11, math.inf, -math.inf, math.nan, "1"])
    elif how == 5:
        d["id"] = rng.choice(["", "x" * rng.randrange(201, 2000), "a\nb", "\x7f"])
    elif how == 6 and arm:
        d["step"] = rng.choice(["teleport", "", "GRASP", "grasp ", "stop\x00", "home" * 60])
    elif how == 7 and arm:
        q = list(d["q"])
        q[rng.randrange(len(q))] = rng.choice([4 * math.pi + 0.01, -100.0, 1e12, math.nan])
        d["q"] = q
    elif how == 8 and arm:
        d["q"] = d["q"][: rng.randrange(len(d["q"]))] or d["q"] + [0.0]
    elif how == 9 and arm:
        d["duration_s"] = rng.choice([-0.001, 60.001, 1e9, math.nan, math.inf])
    elif how == 10 and not arm:
        cup = rng.choice(["2", "63", "00", "01", "-0", "0x1", "1e0", "", " 1", "1 ", "999"])
        d["cups"] = {cup: "on"}
    elif how == 11 and not arm:
        d["cups"] = {"0": rng.choice(["ON", "open", "", 1, True, None, ["on"]])}
    else:
        d["cups" if not arm else "q"] = rng.choice(["on", 0, None, True])
    return json.dumps(d)


GENERATORS: dict[str, Callable[[random.Random, dict[str, Any]], Payload]] = {
    "type confusion": type_confusion,
    "huge int": huge_int,
    "deep nesting": deep_nesting,
    "huge payload": huge_payload,
    "bad unicode": bad_unicode,
    "random bytes": random_bytes,
    "mutation": mutation,
}
# Huge payloads are slow to send: fewer of them.
WEIGHTS = {"huge payload": 1, "deep nesting": 2, "random bytes": 2}


def hostile(rng: random.Random, cell: CellConfig, count: int) -> Iterator[tuple[str, str, Payload]]:
    """(kind of fuzz, target controller, payload), ``count`` of them."""
    kinds = list(GENERATORS)
    weights = [WEIGHTS.get(k, 4) for k in kinds]
    for _ in range(count):
        kind = rng.choices(kinds, weights)[0]
        target = rng.choice(["arm", "valve"])
        yield kind, target, GENERATORS[kind](rng, _valid(cell, target))


# -- the run ---------------------------------------------------------------------------------


class Cell:
    """A simulated cell and a client session on it, with counted executions."""

    def __init__(self, cell: CellConfig, executions: Executions) -> None:
        self.cell = cell
        self.keys = Keys(cell.name)
        self.sim = SimCell(cell, builtin_scene("bin"))
        self.sim.valve.settle_s = 0.0
        executions.wrap(self.sim.arm.server)
        executions.wrap(self.sim.valve.server)
        # The bridge's identity, holding its token: the controllers take commands only so.
        self.session = open_session(cell.zenoh, "client", identity="bridge")
        self.token = self.session.liveliness().declare_token(self.keys.alive("bridge"))
        wait_alive(self.session, self.keys, timeout_s=10.0)

    def key(self, target: str) -> str:
        return self.keys.arm_cmd if target == "arm" else self.keys.valve_cmd

    def send(self, target: str, payload: Payload, timeout_s: float = 5.0) -> Any:
        """The pending replies of one query (iterate to wait for them)."""
        return self.session.get(self.key(target), payload=payload, timeout=timeout_s)

    def close(self) -> None:
        self.session.close()
        self.sim.close()


def one_ack(replies: Any) -> Ack | None:
    """The single strict ack among ``replies``, or None (none, several, error, malformed)."""
    acks = []
    for r in replies:
        if r.ok is None:
            return None
        try:
            acks.append(decode(r.ok.payload.to_bytes(), Ack))
        except MessageError:
            return None
    return acks[0] if len(acks) == 1 else None


def run_hostile(c: Cell, rng: random.Random, count: int, ex: Executions, t: Tally) -> None:
    for kind, target, payload in hostile(rng, c.cell, count):
        before = sum(ex.count.values())
        ack = one_ack(c.send(target, payload))
        t.reply(kind, ack, payload, f"unanswered {kind}")
        if ack is None:
            continue
        if ack.ok or ack.status != "rejected" or sum(ex.count.values()) != before:
            t.wrongly_accepted += 1
            t.problem(f"accepted {kind} ({ack.status}: {ack.reason})", payload)


def run_valid(c: Cell, n: int, t: Tally) -> list[tuple[str, str, str]]:
    """``n`` valid commands, each replayed at once, and some while the original still runs.
    Returns (target, id, payload) of every one, for replays after a restart."""
    sent: list[tuple[str, str, str]] = []
    home = [float(v) for v in c.cell.home_q]
    for i in range(n):
        if i % 2:
            cmd: ArmCommand | ValveCommand = ValveCommand(
                new_id(), "p", "s", "fuzz", {str(i % 2): "on" if i % 4 == 1 else "off"}
            )
            target = "valve"
        else:
            q = [v + (0.05 if i % 4 == 0 else 0.0) for v in home]
            cmd = ArmCommand(new_id(), "p", "s", "fuzz", "pregrasp", q, 0.1)
            target = "arm"
        payload = cmd.to_json()
        sent.append((target, cmd.id, payload))
        # Original and a replay in flight together, then a third after both are answered.
        pending = [c.send(target, payload), c.send(target, payload)]
        acks = [one_ack(p) for p in pending] + [one_ack(c.send(target, payload))]
        for ack in acks:
            t.reply("valid + replays", ack, payload, "unanswered valid command")
            if ack is not None and not ack.ok:
                t.problem(f"valid command refused ({ack.reason})", payload)
        fresh = sum(1 for a in acks if a is not None and not a.duplicate)
        if fresh != 1:  # the original, and nothing else, is answered as not a duplicate
            t.unmarked_replays += max(fresh - 1, 0)
            t.problem(f"{fresh} of 3 sends answered as not duplicates", payload)
    return sent


def run_restart_replays(c: Cell, sent: list[tuple[str, str, str]], t: Tally) -> None:
    for target, _cid, payload in sent:
        ack = one_ack(c.send(target, payload))
        t.reply("replays after restart", ack, payload, "unanswered replay after restart")
        if ack is not None and not ack.duplicate:
            t.unmarked_replays += 1
            t.problem("replay after restart not a duplicate", payload)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=2000, help="hostile messages to send")
    ap.add_argument("--valid", type=int, default=40, help="valid commands (each sent 3 times)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    t = Tally()
    ex = Executions()
    with tempfile.TemporaryDirectory(prefix="multicup-fuzz-") as tmp:
        os.environ["MULTICUP_STATE_DIR"] = tmp
        base = CellConfig.load()
        cell = replace(
            base.with_zenoh(router_endpoint=f"tcp/127.0.0.1:{free_loopback_port()}"),
            joint_speed=6.0,
        )
        t0 = time.perf_counter()
        c = Cell(cell, ex)
        try:
            run_hostile(c, rng, args.count, ex, t)
            sent = run_valid(c, args.valid, t)
        finally:
            c.close()
        # The same cell again, as after a controller restart: the records are its files.
        cell = cell.with_zenoh(router_endpoint=f"tcp/127.0.0.1:{free_loopback_port()}")
        c = Cell(cell, ex)
        try:
            run_restart_replays(c, sent, t)
        finally:
            c.close()
        wall = time.perf_counter() - t0
    t.duplicate_executions = sum(n - 1 for n in ex.count.values() if n > 1)
    print(f"sent                  {t.sent:6d}   ({wall:.1f} s)")
    for kind, n in sorted(t.by_kind.items()):
        print(f"  {kind:<20s}{n:6d}")
    print(f"answered              {t.answered:6d}")
    print(f"unanswered            {t.unanswered:6d}")
    print(f"wrongly accepted      {t.wrongly_accepted:6d}")
    print(f"duplicate executions  {t.duplicate_executions:6d}")
    print(f"replays not marked    {t.unmarked_replays:6d}   (answered without duplicate true)")
    print(f"executions            {sum(ex.count.values()):6d}   (of {len(ex.count)} ids)")
    for line in t.examples:
        print("  e.g.", line)
    bad = t.unanswered + t.wrongly_accepted + t.duplicate_executions + t.unmarked_replays
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
