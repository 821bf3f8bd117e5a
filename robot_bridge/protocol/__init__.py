"""The cell's contract on the wire: the key expressions (:mod:`~robot_bridge.protocol.keys`),
the command, acknowledgement, state and e-stop messages (:mod:`~robot_bridge.protocol.messages`,
checked field by field in :mod:`~robot_bridge.protocol.wire_fields`), the camera's depth frames
(:mod:`~robot_bridge.protocol.frames`) and the planner service's request and reply
(:mod:`~robot_bridge.protocol.plan_messages`). Pure data and checks: no Zenoh session, no
kinematics. The lowest layer of robot_bridge above its errors."""
