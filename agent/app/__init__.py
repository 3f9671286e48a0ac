"""The composition root: the one place that turns a mission file into a flight.

``build_flight`` picks the autopilot (the in-process simulator, or a MAVLink autopilot through
pymavlink or MAVSDK), the camera, and in simulation the world and what its ground truth gives
(the evaluator of the truth-based figures, the oracle); ``Flight.fly`` flies it. The command
line, the lab, the benchmarks and the tests all assemble their flights here, and this package is
the only part of ``agent`` that imports the simulator (``sim``).
"""

from agent.app.flight import Flight, build_flight

__all__ = ["Flight", "build_flight"]
