import json

import pytest

from robot_bridge.errors import MessageError
from robot_bridge.messages import (
    Ack,
    ArmCommand,
    EStop,
    ValveCommand,
    ValveState,
    command_id_of,
    decode,
    new_id,
)


def arm(**over: object) -> dict:
    d = ArmCommand(new_id(), "plan", "scene", "op", "pregrasp", [0.0] * 6, 1.0).to_dict()
    d.update(over)
    return d


def test_round_trips() -> None:
    a = ArmCommand(new_id(), "p", "s", "op", "grasp", [0.1] * 6, 0.5)
    assert decode(a.to_json()) == a
    v = ValveCommand(new_id(), "p", "s", "op", {"0": "on", "1": "off"})
    assert decode(v.to_json(), ValveCommand) == v
    k = Ack(a.id, True, "done", "", {"q": [0.0] * 6})
    assert decode(k.to_json(), Ack) == k
    e = EStop(True, "console", "operator")
    assert decode(e.to_json()) == e
    st = ValveState({"0": {"on": True, "vacuum_kpa": -60.0, "part_present": True}})
    assert decode(st.to_json()) == st


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        ("not json", "not JSON"),
        ("[1, 2]", "JSON object"),
        (json.dumps(arm(v=2)), "protocol version"),
        (json.dumps(arm(type="teleport")), "message.type"),
        (json.dumps(arm(step="dance")), "step"),
        (json.dumps(arm(q=[0.0] * 5)), "6 joint angles"),
        (json.dumps(arm(q=[0.0] * 5 + [float("nan")])), "q"),
        (json.dumps(arm(q=[0.0] * 5 + [100.0])), "radians"),
        (json.dumps(arm(duration_s=-1)), "duration_s"),
        (json.dumps(arm(duration_s=1e6)), "duration_s"),
        (json.dumps(arm(id="")), "id"),
        (json.dumps({k: v for k, v in arm().items() if k != "plan_id"}), "plan_id: missing"),
    ],
)
def test_malformed_arm_commands_are_refused(payload: str, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode(payload, ArmCommand)


def test_valve_command_limits() -> None:
    v = ValveCommand(new_id(), "p", "s", "op", {"0": "on"}).to_dict()
    v["cups"] = {"5": "on"}
    with pytest.raises(MessageError, match="cup index"):
        decode(json.dumps(v), ValveCommand, n_cups=2)
    v["cups"] = {"0": "open"}
    with pytest.raises(MessageError, match="'on' or 'off'"):
        decode(json.dumps(v), ValveCommand, n_cups=2)
    with pytest.raises(MessageError, match="expected 'valve_cmd'"):
        decode(json.dumps(arm()), ValveCommand)


def test_command_id_of_malformed() -> None:
    assert command_id_of('{"id": "abc", "v": 9}') == "abc"
    assert command_id_of("garbage") is None
