"""What the mission machine hears (events) and what it asks for (commands).

The driver turns each command into I/O (the camera, the vehicle, a worker thread, the journal) and
each outcome into an event; ``agent.mission.step.advance`` takes the events one at a time. All of
them are frozen: the machine never shares a thing it may change later.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from agent.area import MissionArea
from agent.autopilot.base import VehicleState
from agent.camera.frame import Footprint, Frame
from agent.compute.map_state import MapState
from agent.compute.seen_shares import CellBlock
from agent.compute.think import Thought
from agent.metrics import StepMetrics
from agent.stop_reason import StopReason

ComputeKind = Literal["fold", "plan", "ahead"]
"""``fold``: fold frames into the map, nothing more; ``plan``: fold, then think from where the
vehicle is (it hovers meanwhile); ``ahead``: fold, then think from where the leg in flight ends."""


# -- what goes into the map ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PendingFrame:
    """A frame taken and not yet folded into the map, with how it is to be folded."""

    frame: Frame
    here_m: tuple[float, float]  # where the vehicle was when it was taken
    cells_per_side: int
    noise_scale: float
    finds_weed: bool
    in_passing: bool  # taken while someone else had the vehicle


@dataclass(frozen=True, eq=False)
class FoldedFrame:
    """A frame as the map took it in: its footprint, its samples and its weed per grid cell."""

    footprint: Footprint
    here_m: tuple[float, float]
    xy_m: np.ndarray
    weed_fraction: np.ndarray
    in_passing: bool
    cells: CellBlock | None = None


@dataclass(frozen=True)
class Target:
    """Where to fly next, at ``alt_m`` (None: the altitude the vehicle flies at)."""

    xy_m: tuple[float, float]
    alt_m: float | None = None


# -- events -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Started:
    """The vehicle is at mission altitude; the budget started at ``budget_t0_s`` (lift-off:
    waiting for the autopilot's pre-arm checks is not flight time)."""

    here_m: tuple[float, float]
    budget_t0_s: float


@dataclass(frozen=True, eq=False)
class FrameTaken:
    """The camera's answer to ``Capture``: a frame, or None (skipped: ``why`` says why)."""

    frame: Frame | None
    here_m: tuple[float, float]
    in_passing: bool = False
    why: str | None = None


@dataclass(frozen=True, eq=False)
class Computed:
    """A ``Compute`` done: the map with its frames folded in and, for ``plan``/``ahead``, the
    decision (``target`` None: nothing left to fly to, ``end_reason`` says why)."""

    kind: ComputeKind
    state: MapState
    folded: tuple[FoldedFrame, ...]
    gp_s: float  # folding the frames
    thought: Thought | None = None
    target: Target | None = None
    end_reason: StopReason | None = None


@dataclass(frozen=True, eq=False)
class RefitReady:
    """A background refit (or a ``CatchUp`` of one) is done: the hyperparameters refitted on an
    earlier snapshot, and the map under them of the observations up to ``state.gp.n``."""

    state: MapState
    seconds: float


@dataclass(frozen=True)
class Charged:
    """The step's compute has been charged to the vehicle's clock (it hovered meanwhile)."""

    here_m: tuple[float, float]
    battery_pct: float | None


@dataclass(frozen=True)
class LegDone:
    """The leg to the last ``Goto`` ended: the vehicle seconds it took, the ground it covered,
    whether it moved and arrived (an interrupted leg moved, a blocked one did not), and why not."""

    travel_s: float
    distance_m: float
    moved: bool
    arrived: bool
    here_m: tuple[float, float]
    note: str | None = None
    blocked: str | None = None
    via_m: tuple[tuple[float, float], ...] = ()  # corners flown around no-fly zones on the way


@dataclass(frozen=True)
class Passing:
    """The vehicle as it is while someone else flies it (the pilot, or nobody over a lost link),
    and how long the link has been lost (the agent's clock; None while it is up: the vehicle's
    own clock stops reaching us with it)."""

    vehicle: VehicleState
    lost_s: float | None = None


@dataclass(frozen=True)
class Ended:
    """The leg in flight ended the mission: the machine abandoned it (``Abandon``), or the
    autopilot failed it (an autopilot error)."""

    reason: StopReason
    message: str


Event = Started | FrameTaken | Computed | RefitReady | Charged | LegDone | Passing | Ended


# -- commands -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Capture:
    """Take a frame (``in_passing``: while someone else has the vehicle)."""

    in_passing: bool = False


@dataclass(frozen=True, eq=False)
class Compute:
    """Fold ``frames`` into ``state`` and, unless ``kind`` is ``fold``, think over ``area`` from
    ``here_m`` at ``alt_m`` with ``pending`` counted as seen, refitting first when ``refit``
    (the machine found one due); in a worker thread."""

    kind: ComputeKind
    state: MapState
    frames: tuple[PendingFrame, ...]
    area: MissionArea
    here_m: tuple[float, float] | None = None
    alt_m: float | None = None
    pending: Footprint | None = None
    refit: bool = False
    left_s: float | None = None  # the budget seconds left when it was asked for


@dataclass(frozen=True, eq=False)
class Refit:
    """Refit the hyperparameters on ``state`` in a worker thread, off the step."""

    state: MapState


@dataclass(frozen=True, eq=False)
class CatchUp:
    """Add to ``refitted`` (a refit off the loop) the observations ``current`` gained since its
    snapshot, in a worker thread (``agent.compute.refit.adopt_refit``); ``RefitReady`` brings it back, and the
    map takes it once nothing more was observed meanwhile, with no compute on the loop."""

    refitted: MapState
    current: MapState


@dataclass(frozen=True)
class Goto:
    """Fly to the target at ``alt_m`` (the target's, else the altitude the vehicle flies at:
    the machine's ``MissionState.leg_alt_m``), through the commander's geofence and failsafes."""

    target: Target
    alt_m: float


@dataclass(frozen=True)
class ChargeCompute:
    """Hover for the compute seconds the schedule charges (the vehicle's clock runs on)."""

    seconds: float


@dataclass(frozen=True, eq=False)
class Record:
    """One step for the journal and ``on_step``: its figures, its frame's samples, what was
    decided; ``state`` and ``footprint`` for an evaluator that knows the ground truth."""

    metrics: StepMetrics
    state: MapState
    footprint: Footprint | None
    observations: tuple[np.ndarray, np.ndarray] | None
    note: str | None
    frame_skipped: bool
    thought: Thought | None
    next_waypoint_m: tuple[float, float] | None
    via_m: tuple[tuple[float, float], ...] = ()  # the corners the leg to this step turned at
    cells: CellBlock | None = None  # the frame's weed per grid cell, as the map took it


@dataclass(frozen=True)
class Abandon:
    """End the mission during the leg in flight: stop riding it out, command nothing more
    (``Ended`` comes back)."""

    reason: StopReason
    message: str


@dataclass(frozen=True)
class Announce:
    """A failsafe event to journal and report (``kind``: "battery reserve", ...)."""

    kind: str
    message: str


@dataclass(frozen=True)
class Stop:
    """The mission is over: return home (when the agent may command) and land."""

    reason: StopReason


Command = Capture | Compute | Refit | CatchUp | Goto | ChargeCompute | Record | Abandon | Announce | Stop
