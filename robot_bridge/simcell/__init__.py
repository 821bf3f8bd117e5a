"""The parts of the simulated cell that :class:`robot_bridge.sim.SimCell` assembles: the arm
and the valve controllers (:mod:`~robot_bridge.simcell.sim_arm`,
:mod:`~robot_bridge.simcell.sim_valve`) on their shared loop
(:mod:`~robot_bridge.simcell.sim_controller`), and the camera that publishes a scene's depth
frames (:mod:`~robot_bridge.simcell.camera`)."""
