"""The composition root: the one place that turns a mission file into a flight.

``build_flight`` picks the autopilot (the in-process simulator, or a MAVLink autopilot through
pymavlink or MAVSDK), the camera, and in simulation the world and what its ground truth gives
(the evaluator of the truth-based figures, the oracle); ``Flight.fly`` flies it. The command
line, the lab, the benchmarks and the tests all assemble their flights here, and this package is
the only part of ``agent`` that imports the simulator (``sim``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from agent.app.flight import Flight, build_flight

__all__ = ["Flight", "build_flight"]


def __getattr__(name: str) -> Any:
    """``Flight`` and ``build_flight`` on first use: the command line's parser and a mission it
    refuses never pay for the mapping stack's imports (jax among them)."""
    if name in __all__:
        from agent.app import flight

        return getattr(flight, name)
    raise AttributeError(f"module 'agent.app' has no attribute {name!r}")
