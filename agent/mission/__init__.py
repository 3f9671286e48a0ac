"""The mission: a pure machine (``step.advance``) fed by one async driver (``driver``).

``events`` holds what the machine hears and says, ``settings`` what it knows of the mission
(built once per flight), ``policy`` its stop and abandon decisions, ``driver`` the I/O; the
compute of a step is ``agent.compute``.
"""
