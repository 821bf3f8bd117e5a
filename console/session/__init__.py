"""The operator session, without viser: :class:`~console.session.operator_session.OperatorSession`
in three layers (``session_core``: control, logins, the planner worker; ``session_planning``:
scenes, grippers, modes, configs; ``operator_session``: approval and the pick cycle), the plan
on screen (``plan_view``), where plans come from (``worker`` in-process, ``service_planner``
over Zenoh), where scenes come from (``scene_loading``) and the live camera feed (``live``,
``latest``)."""
