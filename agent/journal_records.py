"""What a ``log.jsonl`` line may hold: each record checked before anything reads it, and the
hash chain that makes a changed digit show.

Every line a schema-3 journal writes ends with ``"chain": "<16 hex>"``: the first 16 hex digits
of SHA-256 over the previous line's chain and the line's own text up to that field. A line that
was edited, dropped, added or moved breaks the chain at that line. A record of a known kind is
checked for what its readers use (types, finite numbers in range, matching lengths); a bad one is
named by its line and key.
"""

from __future__ import annotations

import hashlib
import math
from typing import Any

CHAIN_KEY = "chain"
CHAIN_SUFFIX = ', "' + CHAIN_KEY + '": "'
CHAIN_HEX = 16
MAX_COORD_M = 1e6  # a field-metre coordinate: farther than any field
MAX_SAMPLES = 100_000  # samples of one frame (a 256 x 256 split is 65 536)
HYPER_KEYS = ("signal_var", "lengthscale", "noise_var")
MAX_BLOCK_CELLS = 1_000_000  # a frame's block of grid cells (a 256-cell grid has 65 536)
MAX_CELL_PX = 2**40  # a frame's pixels on one cell's ground


class RecordError(ValueError):
    """A record that no agent wrote: the message names the key and what was expected."""


def chain_of(previous: str, text: str) -> str:
    """The chain value of a line whose text up to its chain field is ``text``."""
    return hashlib.sha256((previous + "\n" + text).encode("utf-8")).hexdigest()[:CHAIN_HEX]


def chained_line(previous: str, text: str) -> tuple[str, str]:
    """``text`` (a JSON object, no newline) with its chain field added, and that chain."""
    if not text.endswith("}") or text == "{}":
        raise ValueError("expected a non-empty JSON object")
    chain = chain_of(previous, text[:-1])
    return text[:-1] + CHAIN_SUFFIX + chain + '"}', chain


def unchain(previous: str, line: str) -> str:
    """The chain of a chained ``line`` (no newline); ``RecordError`` when it has none, or when it
    does not follow ``previous`` (the line, or one before it, was changed)."""
    at = line.rfind(CHAIN_SUFFIX)
    if at < 0 or not line.endswith('"}') or len(line) - at - len(CHAIN_SUFFIX) - 2 != CHAIN_HEX:
        raise RecordError("it has no chain field, though its journal chains every line")
    chain = line[at + len(CHAIN_SUFFIX) : -2]
    if chain_of(previous, line[:at]) != chain:
        raise RecordError("its chain does not follow the line before it: this line, or one before it, was changed")
    return chain


def _number(record: dict[str, Any], key: str, *, low: float, high: float, optional: bool = False) -> None:
    value = record.get(key)
    if value is None:
        if optional:
            return
        raise RecordError(f"'{key}' is missing, expected a number in [{low:g}, {high:g}]")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RecordError(f"'{key}' is {value!r}, expected a finite number in [{low:g}, {high:g}]")
    if not low <= value <= high:
        raise RecordError(f"'{key}' is {value!r}, expected a number in [{low:g}, {high:g}]")


def _integer(record: dict[str, Any], key: str, *, low: int, optional: bool = False) -> None:
    value = record.get(key)
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise RecordError(f"'{key}' is {value!r}, expected an integer >= {low}")


def _pairs(value: Any, key: str, *, limit: int) -> int:
    if not isinstance(value, list) or len(value) > limit:
        raise RecordError(f"'{key}' is not a list of at most {limit} [x, y] pairs")
    for pair in value:
        if not (
            isinstance(pair, list)
            and len(pair) == 2
            and all(not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) for v in pair)
            and all(abs(v) <= MAX_COORD_M for v in pair)
        ):
            raise RecordError(f"'{key}' holds {pair!r}, expected [x, y] finite field metres")
    return len(value)


def _counts(value: Any, key: str, n: int) -> list[int]:
    if not isinstance(value, list) or len(value) != n:
        raise RecordError(f"'{key}' is not a list of {n} pixel counts")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_CELL_PX:
            raise RecordError(f"'{key}' holds {v!r}, expected a pixel count in [0, {MAX_CELL_PX}]")
    return value


def _cells(cells: Any) -> None:
    if not isinstance(cells, dict):
        raise RecordError("'cells' is not a mapping of row, col, cols, px_m2, weed_px and seen_px")
    for key in ("row", "col"):
        _integer(cells, key, low=0)
    _integer(cells, "cols", low=1)
    _number(cells, "px_m2", low=1e-12, high=1e4)
    seen = cells.get("seen_px")
    n = len(seen) if isinstance(seen, list) else -1
    if n < 1 or n > MAX_BLOCK_CELLS or n % cells["cols"]:
        raise RecordError(
            f"'cells.seen_px' is not a list of whole rows of {cells['cols']} counts (at most {MAX_BLOCK_CELLS})"
        )
    seen_px = _counts(seen, "cells.seen_px", n)
    weed_px = _counts(cells.get("weed_px"), "cells.weed_px", n)
    if any(w > s for w, s in zip(weed_px, seen_px)):
        raise RecordError("'cells.weed_px' counts more weed pixels than 'cells.seen_px' counts pixels in a cell")


def _step(record: dict[str, Any], schema: int) -> None:
    if schema >= 2:
        _integer(record, "flight", low=1)
    _integer(record, "step", low=0)
    for key in ("x_m", "y_m"):
        _number(record, key, low=-MAX_COORD_M, high=MAX_COORD_M)
    _number(record, "budget_used_s", low=0.0, high=1e6)
    _number(record, "time_s", low=-1e9, high=1e12, optional=True)
    for key in ("distance_m", "travel_s", "gp_s", "representation_s", "planning_s", "charged_compute_s", "refit_s"):
        _number(record, key, low=0.0, high=1e9, optional=True)
    _integer(record, "n_observations", low=0, optional=True)
    for key in ("weed_coverage_pct", "map_coverage_pct", "zone_recall_pct", "sprayed_pct"):
        _number(record, key, low=0.0, high=100.0, optional=True)
    for key in ("rmse", "cell_rmse", "mean_variance"):
        _number(record, key, low=0.0, high=1e6, optional=True)
    _number(record, "alt_m", low=0.0, high=1e4, optional=True)
    obs = record.get("observations")
    if obs is not None:
        if not isinstance(obs, dict):
            raise RecordError("'observations' is not a mapping of xy_m and weed_fraction")
        n = _pairs(obs.get("xy_m"), "observations.xy_m", limit=MAX_SAMPLES)
        weed = obs.get("weed_fraction")
        if not isinstance(weed, list) or len(weed) != n:
            raise RecordError(f"'observations.weed_fraction' is not a list of {n} fractions (one per xy_m)")
        for w in weed:
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w <= 1.0:
                raise RecordError(f"'observations.weed_fraction' holds {w!r}, expected a fraction in [0, 1]")
        if record.get("footprint") is None:
            raise RecordError("it has observations but no 'footprint'")
    if record.get("cells") is not None:
        _cells(record["cells"])
        if obs is None:
            raise RecordError("it has 'cells' but no observations")
    fp = record.get("footprint")
    if fp is not None:
        if not isinstance(fp, dict):
            raise RecordError("'footprint' is not a mapping")
        for key in ("x_m", "y_m"):
            _number(fp, key, low=-MAX_COORD_M, high=MAX_COORD_M)
        _number(fp, "side_m", low=1e-3, high=1e4)
        _number(fp, "alt_m", low=0.0, high=1e4, optional=True)
        if fp.get("corners_m") is not None and _pairs(fp["corners_m"], "footprint.corners_m", limit=4) != 4:
            raise RecordError("'footprint.corners_m' is not four [x, y] corners")
    hyper = record.get("hyper")
    if hyper is not None:
        if not isinstance(hyper, dict) or set(hyper) != set(HYPER_KEYS):
            raise RecordError(f"'hyper' is not a mapping of exactly {', '.join(HYPER_KEYS)}")
        for key in HYPER_KEYS:
            _number(hyper, key, low=1e-12, high=1e6)
    if record.get("via_m") is not None:
        _pairs(record["via_m"], "via_m", limit=10_000)
    note = record.get("note")
    if note is not None and not isinstance(note, str):
        raise RecordError(f"'note' is {note!r}, expected text")


def check_record(record: Any, schema: int) -> None:
    """``RecordError`` unless ``record`` (a parsed line of a journal of ``schema``) is one an agent
    writes: an object, with a text ``kind``, and for the kinds the readers use (header, flight,
    step, end, event) the keys they read, each of its type and range."""
    if not isinstance(record, dict):
        raise RecordError(f"it is {type(record).__name__}, expected a JSON object")
    kind = record.get("kind", "step" if schema < 2 else None)
    if not isinstance(kind, str):
        raise RecordError(f"'kind' is {kind!r}, expected text")
    if kind == "header":
        _integer(record, "schema", low=1)
        if not isinstance(record.get("mission_hash"), str):
            raise RecordError(f"'mission_hash' is {record.get('mission_hash')!r}, expected text")
    elif kind in ("flight", "end"):
        _integer(record, "flight", low=1)
    elif kind == "step":
        _step(record, schema)
    elif kind == "event" and not isinstance(record.get("event"), str):
        raise RecordError(f"'event' is {record.get('event')!r}, expected text")
