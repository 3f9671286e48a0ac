"""The autopilot's own failsafes that cover a dead agent, judged from its parameters (no I/O).

When the agent dies (``kill -9``, a crash, a power cut of the companion computer) nothing on the
companion side brings the vehicle home: the autopilot must notice on its own. What it needs:

- ArduPilot: the GCS failsafe (``FS_GCS_ENABLE`` not 0) watching the agent's heartbeat
  (``MAV_GCS_SYSID``, ``SYSID_MYGCS`` before 4.7, the agent's system id: ArduPilot counts only
  that system's heartbeats), the
  battery failsafe (``BATT_FS_LOW_ACT`` / ``BATT_FS_CRT_ACT`` not 0), the fence (``FENCE_ENABLE``
  1 with ``FENCE_ACTION`` not 0). ``FS_OPTIONS`` is reported as it is.
- PX4: the data link loss action (``NAV_DLL_ACT`` not 0), the offboard loss action and timeout
  (``COM_OBL_RC_ACT``, ``COM_OF_LOSS_T`` > 0), the low battery action (``COM_LOW_BAT_ACT`` not
  0) and the geofence action (``GF_ACTION`` not 0).

A parameter the autopilot did not answer for is unknown, and counts as off.

With the agent's fence uploaded to the autopilot (``agent.autopilot.fence_mission``), whether the
autopilot enforces it: ArduPilot ``FENCE_ENABLE`` 1, ``FENCE_TYPE`` with the polygon bit (4) and
``FENCE_ACTION`` not 0; PX4 ``GF_ACTION`` not 0 (``judge_fence``).
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass

ARDUPILOT_PARAMS = (
    "FS_GCS_ENABLE",
    "MAV_GCS_SYSID",
    "FS_OPTIONS",
    "BATT_FS_LOW_ACT",
    "BATT_FS_CRT_ACT",
    "FENCE_ENABLE",
    "FENCE_ACTION",
)
PX4_PARAMS = ("NAV_DLL_ACT", "COM_OBL_RC_ACT", "COM_OF_LOSS_T", "COM_LOW_BAT_ACT", "GF_ACTION")
ARDUPILOT_FENCE_PARAMS = ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION")
PX4_FENCE_PARAMS = ("GF_ACTION",)
FENCE_TYPE_POLYGON = 4  # ArduPilot FENCE_TYPE bit: the inclusion and exclusion polygons
ALIASES = {"MAV_GCS_SYSID": ("MAV_GCS_SYSID", "SYSID_MYGCS")}  # ArduPilot 4.7 renamed SYSID_MYGCS


@dataclass(frozen=True)
class FailsafeFinding:
    """One failsafe the autopilot has (``ok``) or lacks, with the parameters it was judged by."""

    name: str
    ok: bool
    detail: str

    def describe(self) -> str:
        return f"{self.name}: {'on' if self.ok else 'OFF'} ({self.detail})"


def params_to_read(flavour_name: str) -> tuple[str, ...]:
    return PX4_PARAMS if flavour_name == "PX4" else ARDUPILOT_PARAMS


def _show(values: Mapping[str, float | None], *names: str) -> str:
    return ", ".join(f"{n}={'?' if values.get(n) is None else f'{values[n]:g}'}" for n in names)


def _set(values: Mapping[str, float | None], name: str) -> bool:
    v = values.get(name)
    return v is not None and v != 0


def judge_failsafes(
    flavour_name: str, values: Mapping[str, float | None], *, agent_system_id: int
) -> list[FailsafeFinding]:
    """Each failsafe that matters for a dead agent, on or off, from the parameters read."""
    v = values
    if flavour_name == "PX4":
        return [
            FailsafeFinding("data link loss", _set(v, "NAV_DLL_ACT"), _show(v, "NAV_DLL_ACT")),
            FailsafeFinding(
                "offboard loss",
                v.get("COM_OBL_RC_ACT") is not None and (v.get("COM_OF_LOSS_T") or 0.0) > 0,
                _show(v, "COM_OBL_RC_ACT", "COM_OF_LOSS_T"),
            ),
            FailsafeFinding("battery", _set(v, "COM_LOW_BAT_ACT"), _show(v, "COM_LOW_BAT_ACT")),
            FailsafeFinding("geofence", _set(v, "GF_ACTION"), _show(v, "GF_ACTION")),
        ]
    mygcs = v.get("MAV_GCS_SYSID")
    gcs_ok = _set(v, "FS_GCS_ENABLE") and mygcs is not None and int(mygcs) == agent_system_id
    gcs_detail = _show(v, "FS_GCS_ENABLE", "MAV_GCS_SYSID", "FS_OPTIONS")
    if _set(v, "FS_GCS_ENABLE") and mygcs is not None and int(mygcs) != agent_system_id:
        gcs_detail += f"; it watches system {int(mygcs)}, the agent is system {agent_system_id}"
    return [
        FailsafeFinding("GCS heartbeat loss", gcs_ok, gcs_detail),
        FailsafeFinding(
            "battery",
            _set(v, "BATT_FS_LOW_ACT") or _set(v, "BATT_FS_CRT_ACT"),
            _show(v, "BATT_FS_LOW_ACT", "BATT_FS_CRT_ACT"),
        ),
        FailsafeFinding(
            "fence", _set(v, "FENCE_ENABLE") and _set(v, "FENCE_ACTION"), _show(v, "FENCE_ENABLE", "FENCE_ACTION")
        ),
    ]


def fence_params_to_read(flavour_name: str) -> tuple[str, ...]:
    return PX4_FENCE_PARAMS if flavour_name == "PX4" else ARDUPILOT_FENCE_PARAMS


def judge_fence(flavour_name: str, values: Mapping[str, float | None]) -> tuple[bool, str]:
    """Whether the autopilot enforces a polygon fence it holds, and the parameters that say so."""
    v = values
    if flavour_name == "PX4":
        return _set(v, "GF_ACTION"), _show(v, "GF_ACTION")
    fence_type = v.get("FENCE_TYPE")
    enabled = (
        v.get("FENCE_ENABLE") == 1
        and fence_type is not None
        and int(fence_type) & FENCE_TYPE_POLYGON != 0
        and _set(v, "FENCE_ACTION")
    )
    return enabled, _show(v, "FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION")


async def read_failsafe_params(
    read: Callable[[str], Awaitable[float | None]], flavour_name: str, names: Sequence[str] | None = None
) -> dict[str, float | None]:
    """The parameters ``judge_failsafes`` needs (or ``names``), each by the first of its names the
    autopilot answers for (``read``: None when it does not)."""
    values: dict[str, float | None] = {}
    for name in params_to_read(flavour_name) if names is None else names:
        value = None
        for alias in ALIASES.get(name, (name,)):
            value = await read(alias)
            if value is not None:
                break
        values[name] = value
    return values


def missing(findings: list[FailsafeFinding]) -> list[FailsafeFinding]:
    return [f for f in findings if not f.ok]
