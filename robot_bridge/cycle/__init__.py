"""One pick cycle, as the bridge runs it: what the cycle needs from the bridge
(:mod:`~robot_bridge.cycle.host`), the approval bound to a grasp
(:mod:`~robot_bridge.cycle.approval`, :mod:`~robot_bridge.cycle.approval_records`), what the
bridge hears from the cell (:mod:`~robot_bridge.cycle.cell_inputs`,
:mod:`~robot_bridge.cycle.held_cups`), one command and its ack
(:mod:`~robot_bridge.cycle.command_query`), the steps (:mod:`~robot_bridge.cycle.pick_sequence`),
the safe state (:mod:`~robot_bridge.cycle.safe_state`) and the recovery after a crash
(:mod:`~robot_bridge.cycle.recovery`). :class:`robot_bridge.bridge.Bridge` composes them."""
