"""The compute of a mission, pure: frozen settings and arrays in, new values out.

``settings`` holds what the compute needs of the mission (built once per flight, never from the
mission file here), ``map_state`` what the agent has learnt (the GP and the ground seen) and how a
frame is folded in, ``schedule`` when the hyperparameters are refitted and ``refit`` how,
``covariance`` the planner's covariance of the exact map, and ``think`` a step's representation
and plan. The mission machine (``agent.mission.step``) decides when each runs.
"""
