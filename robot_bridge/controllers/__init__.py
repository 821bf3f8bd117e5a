"""The controller side of the protocol: a queryable that checks every command, answers a
malformed one with an error reply and never executes a command id twice
(:mod:`~robot_bridge.controllers.controller`), on a durable record of executed ids
(:mod:`~robot_bridge.controllers.command_record`). The simulated arm and valve
(:mod:`robot_bridge.simcell`) are built on it; a real controller answers the same way."""
