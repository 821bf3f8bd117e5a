"""Zenoh, the cell's way: who may do what on which key (:mod:`~robot_bridge.network.cell_acl`),
each component's credentials (:mod:`~robot_bridge.network.cell_credentials`), opening a session
as one identity (:mod:`~robot_bridge.network.zenoh_session`), the e-stop's two keys
(:mod:`~robot_bridge.network.estop`) and waiting for liveliness tokens
(:mod:`~robot_bridge.network.liveliness`)."""
