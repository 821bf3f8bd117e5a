"""The planner as a Zenoh service: the workers that answer ``plan_request`` queries
(:mod:`~robot_bridge.service.planner_service`), the client that spreads requests over the live
workers (:mod:`~robot_bridge.service.planner_client`) and the workers' record of answered
requests (:mod:`~robot_bridge.service.plan_record`)."""
