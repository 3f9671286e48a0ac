"""Why a mission ended: one name for every stop and abandon decision. The values are the words
the journal's end line and the run summary write (``StopReason`` is a ``str``)."""

from __future__ import annotations

from enum import StrEnum


class StopReason(StrEnum):
    """Why a mission ended (the value is what the journal and the summary say)."""

    BUDGET = "budget"  # the budget ran out
    RETURN_RESERVE = "return reserve"  # flying the next leg would leave too little to return
    BATTERY_RESERVE = "battery reserve"  # the battery at or below failsafe.battery_reserve_pct
    MAP_COMPLETE = "map complete"  # the planner found no field cell left unseen
    MAP_CERTAIN = "map certain"  # the mean posterior variance reached stop_when.mean_variance_below
    NO_ADMISSIBLE_WAYPOINT = "no admissible waypoint"  # the geofence refused the ground left
    CAMERA_FAILED = "camera failed"  # camera.max_failed_frames captures in a row gave no frame
    LAWNMOWER_COMPLETE = "lawnmower complete"  # a baseline's route is done
    RANDOM_COMPLETE = "random complete"
    ORACLE_COMPLETE = "oracle complete"
    LINK_LOST = "link lost"  # no heartbeat for longer than failsafe.link_lost_give_up_s
    PILOT_OVERRIDE = "pilot override"  # a pilot took the vehicle under on_pilot_override: end
    TELEMETRY_IMPLAUSIBLE = "telemetry implausible"  # still implausible after implausible_hold_s
    AUTOPILOT_ERROR = "autopilot error"  # the autopilot failed a command
    INTERRUPTED = "interrupted"  # a signal asked the process to end (agent.signals)
    DISK_FULL = "disk full"  # the journal could not be written: what is not on disk cannot be resumed
    JOURNAL_ERROR = "journal error"
    ERROR = "error"  # the mission ended without another reason (an exception)
