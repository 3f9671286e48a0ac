"""A mission continued from its journal: after a crash (``--resume``) or with the next battery
(``--continue``). The map, the ground seen and the hyperparameters are rebuilt from the journal's
observations; the new flight starts a budget of its own and appends to the same log.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from agent.area import MissionArea
from agent.camera.frame import Footprint
from agent.compute.map_state import MapState, fold_cells, mark_seen
from agent.compute.refit import sparse_by_cost
from agent.compute.seen_shares import CellBlock, cells_from_record
from agent.config import MissionConfig
from agent.journal import JournalContents, JournalError, read_journal
from agent.mapping.gp import Hyperparameters
from agent.mapping.scalable import SparseNote
from agent.memory_estimate import EarlierFlights
from agent.metrics import StepMetrics
from agent.mission.settings import FlightSettings

STEP_FIELDS = tuple(StepMetrics.__dataclass_fields__)


@dataclass(frozen=True)
class Resumed:
    """What the earlier flights left: the map, every footprint seen (in order), the journal."""

    map: MapState
    footprints: tuple[Footprint, ...]
    journal: JournalContents

    @property
    def flight(self) -> int:
        """The number of the flight that continues the mission."""
        return self.journal.flights + 1

    @property
    def steps(self) -> int:
        return len(self.journal.steps)

    @property
    def unfinished_s(self) -> float | None:
        """The budget seconds the last flight had used when its log stopped, if it stopped
        without an end line (the agent was killed in the air); None if it ended."""
        records = self.journal.records
        flights = [int(r.get("flight", 1)) for r in records if r.get("kind") == "flight"]
        if not flights:
            return None
        last = flights[-1]
        if any(r.get("kind") == "end" and int(r.get("flight", 1)) == last for r in records):
            return None
        used = [float(r["budget_used_s"]) for r in self.journal.steps if int(r.get("flight", 1)) == last]
        return max(used, default=0.0)


def footprint_of(record: dict[str, Any]) -> Footprint | None:
    f = record.get("footprint")
    if f is None:
        return None
    corners = f.get("corners_m")
    return Footprint(
        float(f["x_m"]),
        float(f["y_m"]),
        float(f["side_m"]),
        alt_m=f.get("alt_m"),
        corners_m=None if corners is None else tuple((float(x), float(y)) for x, y in corners),
    )


def _sparse_note(form: Any) -> SparseNote | None:
    """The note of a step's ``map`` (``ScalableGP.form``, journaled where the map went sparse)."""
    if not isinstance(form, dict) or form.get("form") != "sparse":
        return None
    reason, n = form.get("sparse_reason"), form.get("sparse_at_observations")
    if not isinstance(reason, str) or not isinstance(n, int) or isinstance(n, bool):
        return None
    return SparseNote(reason, n)


def _block(record: dict[str, Any], area: MissionArea) -> CellBlock:
    """A step's block of cells, on this mission's grid (``JournalError`` where it does not fit)."""
    try:
        block = cells_from_record(record["cells"])
    except ValueError as exc:
        raise JournalError(f"step {record.get('step')}: its cells do not hold together ({exc})") from None
    if not block.fits(area.grid):
        raise JournalError(
            f"step {record.get('step')}: its cells reach past the mission's {area.grid.ny} x {area.grid.nx} grid: "
            "the journal is of another mission"
        )
    return block


def rebuild_map(
    records: list[dict[str, Any]], area: MissionArea, flight: FlightSettings
) -> tuple[MapState, tuple[Footprint, ...]]:
    """The map of every observation in ``records`` (the journal's step lines), under the last
    hyperparameters they were taken with, and the footprints in the order they were seen."""
    settings = flight.step
    state = MapState.initial(area, flight.compute)
    xy, weed, noise, footprints = [], [], [], []
    hyper = None
    went: SparseNote | None = None  # when and why the flights' map went sparse, as they journaled it
    for r in records:
        if r.get("kind") != "step":
            continue
        if r.get("hyper") is not None:
            hyper = Hyperparameters(**r["hyper"])
        went = _sparse_note(r.get("map")) or went
        obs = r.get("observations")
        if obs is None:
            continue
        fp = footprint_of(r)
        if fp is None:
            raise JournalError(f"step {r.get('step')} has observations but no footprint: the journal cannot be resumed")
        xy.append(np.asarray(obs["xy_m"], dtype=float).reshape(-1, 2))
        weed.append(np.asarray(obs["weed_fraction"], dtype=float).reshape(-1))
        noise.append(np.full(weed[-1].shape[0], settings.noise_scale(fp)))
        footprints.append(fp)
        state = mark_seen(state, fp, finds_weed=fp.finds_weed(settings.detect_alt_m))
        if r.get("cells") is not None:
            state = fold_cells(state, _block(r, area), fp)
    if xy:
        # One factorisation of every observation, in the form a refit of them takes (sparse past
        # gp.sparse_above, or by cost): O(what the sparse map holds), never the exact map of them all first.
        load_hyper = state.gp.hyper if hyper is None else hyper
        weed_all = np.concatenate(weed)
        sparse = sparse_by_cost(state, weed_all.shape[0], load_hyper, flight.compute)
        gp = state.gp.fitted(
            state.unit.to_unit(np.concatenate(xy)), weed_all, np.concatenate(noise), load_hyper, sparse=sparse
        )
        if went is not None:  # loaded sparse: it went sparse where and why the flights said, not here
            gp = gp.noted(went)
        state = replace(state, gp=gp, frames_at_refit=state.frames)
    elif hyper is not None:
        state = replace(state, gp=state.gp.refit(hyper))
    return state, tuple(footprints)


def load_run(
    run_dir: Path, mission: MissionConfig, area: MissionArea, settings: FlightSettings | None = None
) -> Resumed:
    """The earlier flights of ``run_dir``, checked to be this mission's (``JournalError`` if not);
    the map rebuilt under ``settings`` (default: the mission's, ``FlightSettings.from_mission``)."""
    contents = read_journal(run_dir)
    header = contents.header
    if header is None:
        raise JournalError(
            f"{run_dir / 'log.jsonl'} has no header line (written before journal schema 2): "
            "it cannot be resumed or continued"
        )
    if header.get("mission_hash") != mission.identity_hash():
        raise JournalError(
            f"{run_dir} is the journal of another mission (mission hash {header.get('mission_hash')}, "
            f"this mission's is {mission.identity_hash()}): only the budget, output_dir and autopilot "
            "may change between flights of one mission"
        )
    flight = settings if settings is not None else FlightSettings.from_mission(mission, area)
    state, footprints = rebuild_map(contents.records, area, flight)
    return Resumed(state, footprints, contents)


def earlier_flights(contents: JournalContents) -> EarlierFlights:
    """What the journal's flights leave in the map a ``--continue`` loads: its observations,
    its frames and the last lengthscale (``agent.memory_estimate`` counts them)."""
    n = frames = 0
    ell = None
    for r in contents.steps:
        if r.get("hyper") is not None:
            ell = float(r["hyper"]["lengthscale"])
        obs = r.get("observations")
        if obs is not None:
            n += len(obs["weed_fraction"])
            frames += 1
    return EarlierFlights(observations=n, frames=frames, lengthscale=ell)


def earlier_steps(contents: JournalContents) -> list[tuple[int, StepMetrics]]:
    """Every step line of the journal as ``(flight, StepMetrics)``."""
    out = []
    for r in contents.steps:
        fields: dict[str, Any] = {k: r[k] for k in STEP_FIELDS if k in r}
        out.append((int(r.get("flight", 1)), StepMetrics(**fields)))
    return out
