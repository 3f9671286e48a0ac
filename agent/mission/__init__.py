"""The mission: a pure machine (``step.advance``) fed by one async driver (``driver``).

``events`` holds what the machine hears and says, ``settings`` what it knows of the mission,
``think`` the pure compute of a step, ``driver`` the I/O.
"""
