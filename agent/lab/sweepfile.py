"""The sweep file: a base mission and the axes it varies, expanded into validated runs.

A sweep is YAML::

    name: planners                       # the sweep directory's default name
    base: ../missions/weedmap000.yaml    # a mission file, or an inline mission mapping
    axes:                                # each a mission key with a list of values: the cross product
      planner.kind: [ipp, lawnmower, oracle, random]
      budget_s: [900]
    zip:                                 # groups of axes that vary together (equal lengths)
      - {field.synthetic.seed: [1, 2], field.synthetic.size_m: [[60, 40], [200, 200]]}
    starts: {random: 10, seed: 0}        # random in-field start points, per field
    run_timeout_s: 1800                  # a run still flying after this long fails

Every axis value is checked against the mission schema on its own (the message names the axis,
the value and the mission key's own message), then every combination, all before any run
starts. Relative paths in the base mission are relative to the base file, those in axis values
to the sweep file. A run's identity is a hash of its resolved mission, so the same mission in
two sweeps, or twice in one, is one run.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, get_args, get_origin

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agent.config import (
    ConfigError,
    MissionConfig,
    parse_mission,
    read_yaml,
    validate_mapping,
)

MAX_RUNS = 100_000
PATH_KEYS = (("field", "image"), ("world", "image"), ("area", "file"), ("autopilot", "signing_key_file"))
# Axes whose values are repetitions of one experiment (pooled into mean ± std), not conditions.
REPLICATE_KEYS = ("seed", "vehicle.start_m", "field.synthetic.seed")
IPP_ONLY_PLANNER_KEYS = (
    "horizon",
    "lambda_cost",
    "lambda_visit",
    "max_paths",
    "candidate_spacing_m",
    "objective",
    "weed",
)
BASELINE_PLANNERS_IGNORE = ("representation", *(f"planner.{k}" for k in IPP_ONLY_PLANNER_KEYS))


class StartsConfig(BaseModel):
    """``random`` start points drawn uniformly over each field (seeded by ``seed``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    random: Annotated[int, Field(ge=1, le=10_000)]
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0  # numpy's seed range


class SweepFile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=100)] | None = None
    base: str | dict[str, Any] | None = None
    axes: dict[str, list[Any]] = {}
    zip: list[dict[str, list[Any]]] = []
    starts: StartsConfig | None = None
    run_timeout_s: Annotated[float, Field(gt=0, le=7 * 86400)] = 3600.0


@dataclass(frozen=True)
class PlannedRun:
    """One mission of a sweep. ``axes`` holds the value of every axis for this run (JSON-safe)."""

    run_id: str
    mission: MissionConfig
    axes: dict[str, Any]
    method: str
    field_label: str

    @property
    def start_m(self) -> tuple[float, float] | None:
        s = self.mission.vehicle.start_m
        return None if s is None else (float(s[0]), float(s[1]))


@dataclass(frozen=True)
class SweepPlan:
    name: str
    source: str
    runs: list[PlannedRun]
    axis_keys: list[str]
    run_timeout_s: float

    def describe(self) -> dict[str, Any]:
        """The resolved sweep as plain data (written to the sweep directory as ``sweep.yaml``)."""
        return {
            "name": self.name,
            "source": self.source,
            "run_timeout_s": self.run_timeout_s,
            "axes": self.axis_keys,
            "runs": [
                {"run_id": r.run_id, "method": r.method, "field": r.field_label, "axes": r.axes} for r in self.runs
            ],
        }


# -- mission keys ---------------------------------------------------------------------------------


def _submodel(annotation: Any) -> type[BaseModel] | None:
    for a in get_args(annotation) or (annotation,):
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
    return None


def _is_mapping(annotation: Any) -> bool:
    return any(get_origin(a) is dict or a is dict for a in (get_args(annotation) or ()) + (annotation,))


def check_key(key: str) -> str | None:
    """Why ``key`` (dotted, e.g. ``planner.kind``) is not a mission key, or None when it is."""
    if not key or any(not p for p in key.split(".")):
        return f"'{key}' is not a dotted mission key such as planner.kind"
    model: type[BaseModel] = MissionConfig
    parts = key.split(".")
    for i, part in enumerate(parts):
        where = ".".join(parts[:i])
        if part not in model.model_fields:
            allowed = ", ".join(model.model_fields)
            return f"unknown mission key '{part}'" + (f" in '{where}'" if where else "") + f"; allowed keys: {allowed}"
        annotation = model.model_fields[part].annotation
        sub = _submodel(annotation)
        if sub is not None:
            model = sub
            continue
        if _is_mapping(annotation):
            return None  # a free-form section (e.g. representation.voronoi): its kind checks it
        if i < len(parts) - 1:
            return f"'{'.'.join(parts[: i + 1])}' is a value, not a section, so '{key}' names nothing"
    return None


def set_path(data: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    """A deep copy of ``data`` with the dotted ``key`` set to ``value`` (sections made as needed)."""
    out = copy.deepcopy(data)
    node = out
    parts = key.split(".")
    for part in parts[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[parts[-1]] = copy.deepcopy(value)
    return out


def _absolute_paths(data: dict[str, Any], base_dir: Path) -> dict[str, Any]:
    """``data`` with its path-valued keys made absolute against ``base_dir``."""
    out = copy.deepcopy(data)
    for section, key in PATH_KEYS:
        node = out.get(section)
        if isinstance(node, dict) and isinstance(node.get(key), str) and not Path(node[key]).is_absolute():
            node[key] = str((base_dir / node[key]).resolve())
    area = out.get("area")
    zones = area.get("exclusions") if isinstance(area, dict) else None
    for zone in zones if isinstance(zones, list) else []:  # each no-fly zone's own file
        if isinstance(zone, dict) and isinstance(zone.get("file"), str) and not Path(zone["file"]).is_absolute():
            zone["file"] = str((base_dir / zone["file"]).resolve())
    return out


def _axis_value(key: str, value: Any, base_dir: Path) -> Any:
    """An axis value with any path in it made absolute against the sweep file's folder."""
    probe = _absolute_paths(set_path({}, key, value), base_dir)
    node: Any = probe
    for part in key.split("."):
        node = node[part]
    return node


# -- loading --------------------------------------------------------------------------------------


def _describe(error: dict[str, Any]) -> str:
    loc = ".".join(str(p) for p in error["loc"])
    message = error["msg"].removeprefix("Value error, ")
    if error["type"] == "extra_forbidden":
        return f"unknown key '{loc}'; allowed keys: {', '.join(SweepFile.model_fields)}"
    value = error.get("input")
    shown = "a mapping" if isinstance(value, dict) else repr(value)
    return f"{loc}: {shown} is not allowed: {message}"


def load_sweep(path: str | Path) -> SweepPlan:
    """Read, validate and expand a sweep file. Raises ``ConfigError`` naming every problem."""
    p = Path(path)
    data = read_yaml(p)
    return parse_sweep(data, source=str(p), base_dir=p.parent.resolve(), default_name=p.stem)


def parse_sweep(data: Any, *, source: str = "sweep", base_dir: Path, default_name: str = "sweep") -> SweepPlan:
    """Validate and expand parsed sweep YAML. Raises ``ConfigError`` before any run is made."""
    sweep = validate_mapping(SweepFile, data, source=source, what="a sweep file", describe=_describe)
    base = _base_mission(sweep.base, base_dir, source)
    _check_size(sweep, source)
    dims, keys = _dimensions(sweep, base, base_dir, source)
    combos = [dict(itertools.chain.from_iterable(d.items() for d in combo)) for combo in itertools.product(*dims)]
    if sweep.starts is not None:
        combos = _with_starts(combos, base, sweep.starts, base_dir, source)
        keys = keys + ["vehicle.start_m"]
    if len(combos) > MAX_RUNS:
        raise ConfigError([f"the sweep expands to {len(combos)} runs; at most {MAX_RUNS} are allowed"], source=source)
    name = sweep.name or default_name
    runs = _runs(combos, base, keys, name, source, base_dir)
    _check_fields(runs, source)
    return SweepPlan(name=name, source=source, runs=runs, axis_keys=keys, run_timeout_s=sweep.run_timeout_s)


NO_RUN_KEYS = ("output_dir", "name")  # a mission key that changes where or how a run is filed, not the run


def _check_size(sweep: SweepFile, source: str) -> None:
    """The run count from the axes' lengths alone, refused over ``MAX_RUNS`` before any value is
    checked or any combination built; an axis that cannot change a run refused too."""
    problems = [
        f"axis '{key}': it cannot change a run (the sweep files each run under its own id); leave it out"
        for group in [sweep.axes, *sweep.zip]
        for key in group
        if key in NO_RUN_KEYS
    ]
    count = 1
    for values in sweep.axes.values():
        count *= max(1, len(values))
    for group in sweep.zip:
        count *= max(1, min((len(v) for v in group.values()), default=1))
    if sweep.starts is not None:
        count *= sweep.starts.random
    if count > MAX_RUNS:
        problems.append(f"the sweep expands to {count} runs; at most {MAX_RUNS} are allowed")
    if problems:
        raise ConfigError(problems, source=source)


def _base_mission(base: str | dict[str, Any] | None, base_dir: Path, source: str) -> dict[str, Any]:
    if base is None:
        data: Any = {}
        folder = base_dir
    elif isinstance(base, str):
        path = Path(base) if Path(base).is_absolute() else base_dir / base
        data = read_yaml(path) or {}
        folder = path.parent.resolve()
    else:
        data, folder = base, base_dir
    if not isinstance(data, dict):
        raise ConfigError([f"base: a mission must be a mapping of keys, got {type(data).__name__}"], source=source)
    data = _absolute_paths(data, folder)
    try:
        parse_mission(data, source="base mission", base_dir=folder)
    except ConfigError as exc:
        raise ConfigError([f"base mission: {p}" for p in exc.problems], source=source) from None
    return data


def _dimensions(
    sweep: SweepFile, base: dict[str, Any], base_dir: Path, source: str
) -> tuple[list[list[dict[str, Any]]], list[str]]:
    """One list of assignments per axis or zip group, each value already checked on its own."""
    problems: list[str] = []
    groups: list[dict[str, list[Any]]] = [{k: v} for k, v in sweep.axes.items()] + list(sweep.zip)
    seen: set[str] = set()
    dims: list[list[dict[str, Any]]] = []
    for g, group in enumerate(groups):
        label = "axis" if g < len(sweep.axes) else f"zip group {g - len(sweep.axes) + 1}, axis"
        if not group:
            problems.append(f"zip group {g - len(sweep.axes) + 1}: empty; give at least one axis")
            continue
        lengths = {k: len(v) for k, v in group.items()}
        if len(set(lengths.values())) > 1:
            problems.append(
                f"zip group {g - len(sweep.axes) + 1}: axes of different lengths {lengths}; they vary together"
            )
        for key, values in group.items():
            if key in seen:
                problems.append(f"{label} '{key}': given twice; each mission key may be one axis only")
            seen.add(key)
            bad = check_key(key)
            if bad is not None:
                problems.append(f"{label} '{key}': {bad}")
                continue
            if key == "vehicle.start_m" and sweep.starts is not None:
                problems.append(f"{label} '{key}': give either this axis or 'starts', not both")
            if not values:
                problems.append(f"{label} '{key}': an empty list of values; give at least one")
            for value in values:
                try:
                    parse_mission(set_path(base, key, _axis_value(key, value, base_dir)), source="", base_dir=base_dir)
                except ConfigError as exc:
                    problems += [f"{label} '{key}', value {_show(value)}: {p}" for p in exc.problems]
        n = min(lengths.values()) if lengths else 0
        dims.append([{k: _axis_value(k, group[k][i], base_dir) for k in group} for i in range(n)])
    if problems:
        raise ConfigError(problems, source=source)
    return dims, [k for group in groups for k in group]


def _show(value: Any) -> str:
    return "a mapping" if isinstance(value, dict) else repr(value)


def _mission(base: dict[str, Any], assignment: dict[str, Any], base_dir: Path, source: str = "") -> MissionConfig:
    data = base
    for key in sorted(assignment, key=lambda k: k.count(".")):  # a section first, then keys inside it
        data = set_path(data, key, assignment[key])
    return parse_mission(data, source=source, base_dir=base_dir)


def _with_starts(
    combos: list[dict[str, Any]], base: dict[str, Any], starts: StartsConfig, base_dir: Path, source: str
) -> list[dict[str, Any]]:
    """Each combination once per random start point of its field (the same points for every
    combination on the same field)."""
    cache: dict[str, np.ndarray] = {}
    out = []
    for combo in combos:
        mission = _mission(base, combo, base_dir)
        key = _ground_key(mission)
        if key not in cache:
            cache[key] = _random_starts(mission, starts, source)
        for xy in cache[key]:
            out.append({**combo, "vehicle.start_m": [round(float(xy[0]), 2), round(float(xy[1]), 2)]})
    return out


def _ground(mission: MissionConfig) -> dict[str, Any]:
    """What a run flies over, as data: its field, or its area with the world under it."""
    if mission.area is None:
        return mission.field.model_dump(mode="json")
    world = None if mission.world is None else mission.world.model_dump(mode="json")
    return {"area": mission.area.model_dump(mode="json"), "world": world}


def _ground_key(mission: MissionConfig) -> str:
    """What a run's start points are drawn over (``_ground``), as one string."""
    return json.dumps(_ground(mission), sort_keys=True)


def _area_starts(mission: MissionConfig, starts: StartsConfig, source: str) -> np.ndarray:
    """Start points drawn uniformly over the area's mapped ground (the boundary less its zones)."""
    import shapely

    from agent.area_source import resolve_area

    try:
        mapped = resolve_area(mission).geometry.mapped_m
    except ConfigError as exc:
        raise ConfigError([f"starts: {p}" for p in exc.problems], source=source) from None
    rng = np.random.default_rng(starts.seed)
    x0, y0, x1, y1 = mapped.bounds
    found: list[np.ndarray] = []
    need = starts.random
    while need > 0:
        batch = rng.uniform((x0, y0), (x1, y1), size=(4 * need + 16, 2))
        batch = batch[shapely.contains_xy(mapped, batch[:, 0], batch[:, 1])][:need]
        found.append(batch)
        need -= len(batch)
    return np.concatenate(found)


def _random_starts(mission: MissionConfig, starts: StartsConfig, source: str) -> np.ndarray:
    if mission.area is not None:
        return _area_starts(mission, starts, source)
    s = mission.field.synthetic
    if mission.field.image is None and s is not None:  # a synthetic field is field everywhere
        rng = np.random.default_rng(starts.seed)
        w, h = s.size_m
        return rng.uniform((0.0, 0.0), (w, h), size=(starts.random, 2))
    from agent.app.ground import load_field

    try:
        field = load_field(mission)
    except ConfigError as exc:
        raise ConfigError([f"starts: {p}" for p in exc.problems], source=source) from None
    return field.random_points(starts.random, seed=starts.seed)


def canonical_mission(mission: MissionConfig) -> dict[str, Any]:
    """What makes a run: the resolved mission less its name and output folder, and, for a
    baseline planner, less the receding-horizon settings it never reads."""
    data = mission.model_dump(mode="json")
    data.pop("name")
    data.pop("output_dir")
    if mission.planner.kind != "ipp":  # dropped, not reset: a baseline's id must not follow their defaults
        data.pop("representation")
        for key in IPP_ONLY_PLANNER_KEYS:
            data["planner"].pop(key)
    return data


def run_id(mission: MissionConfig) -> str:
    blob = json.dumps(canonical_mission(mission), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _runs(
    combos: list[dict[str, Any]], base: dict[str, Any], keys: list[str], name: str, source: str, base_dir: Path
) -> list[PlannedRun]:
    problems: list[str] = []
    runs: dict[str, PlannedRun] = {}
    for combo in combos:
        try:
            mission = _mission(base, combo, base_dir)
        except ConfigError as exc:
            shown = ", ".join(f"{k}={_show(v)}" for k, v in combo.items())
            problems += [f"run with {shown}: {p}" for p in exc.problems]
            continue
        rid = run_id(mission)
        if rid in runs:
            continue
        mission = mission.model_copy(update={"name": f"{name}-{rid[:8]}"})
        runs[rid] = PlannedRun(
            run_id=rid,
            mission=mission,
            axes=json.loads(json.dumps(combo)),
            method=method_label(mission, combo),
            field_label="",
        )
        if len(problems) > 20:
            break
    if problems:
        raise ConfigError(problems, source=source)
    labels = field_labels([r.mission for r in runs.values()])
    return [
        PlannedRun(run_id=r.run_id, mission=r.mission, axes=r.axes, method=r.method, field_label=labels[i])
        for i, r in enumerate(runs.values())
    ]


def method_label(mission: MissionConfig, combo: dict[str, Any]) -> str:
    """What a run compares: the planner (with its representation for the IPP) and the value of
    every other axis that is neither a replicate (seed, start point) nor a condition of the
    field (the field, area or world itself, the budget: see ``field_labels``)."""
    kind = mission.planner.kind
    parts = [f"{kind}/{mission.representation.kind}" if kind == "ipp" else kind]
    for key in sorted(combo):
        if (
            key in REPLICATE_KEYS
            or key.split(".")[0] in ("field", "area", "world")
            or key in ("planner.kind", "representation.kind", "budget_s")
        ):
            continue
        if kind != "ipp" and key.startswith(BASELINE_PLANNERS_IGNORE):
            continue
        parts.append(f"{key.rsplit('.', 1)[-1]}={_compact(combo[key])}")
    return " ".join(parts)


def _compact(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))


def _field_family(mission: MissionConfig) -> dict[str, Any]:
    data = _ground(mission)
    if mission.area is not None:
        return {"area": data}
    if isinstance(data.get("synthetic"), dict):
        data["synthetic"].pop("seed", None)
    return data


def field_labels(missions: list[MissionConfig]) -> list[str]:
    """A short name for each mission's field family: the image's name, or the generator's
    regime and size (synthetic seeds are replicates of one family), with the budget when the
    sweep flies one family on several. Distinct families that would share a name get ``#2``…"""
    names: dict[str, str] = {}
    taken: dict[str, int] = {}
    budgets: dict[str, set[float]] = {}
    for m in missions:
        budgets.setdefault(json.dumps(_field_family(m), sort_keys=True), set()).add(m.budget_s)
    out = []
    for m in missions:
        family = json.dumps(_field_family(m), sort_keys=True)
        several = len(budgets[family]) > 1
        if several:
            family += f"@{m.budget_s:g}"
        if family not in names:
            if m.area is not None:
                label = _area_label(m)
            elif m.field.image is not None:
                label = Path(m.field.image).stem
            else:
                s = m.field.synthetic
                assert s is not None
                regime = getattr(s, "regime", None) or "default"
                label = f"synthetic {regime} {s.size_m[0]:g}x{s.size_m[1]:g} m"
            if several:
                label += f", {m.budget_s:g} s"
            taken[label] = taken.get(label, 0) + 1
            names[family] = label if taken[label] == 1 else f"{label} #{taken[label]}"
        out.append(names[family])
    return out


def _area_label(mission: MissionConfig) -> str:
    a, w = mission.area, mission.world
    assert a is not None
    where = Path(a.file).stem if a.file is not None else "inline area"
    if a.heading_deg is not None:
        where += f", heading {a.heading_deg:g}°"
    if w is None:
        return f"{where} (no world)"
    under = (
        Path(w.image).stem if w.image is not None else f"synthetic {(w.synthetic and w.synthetic.regime) or 'default'}"
    )
    return f"{where} over {under}"


def _check_areas(runs: list[PlannedRun], source: str) -> list[str]:
    """Each area is resolved once: its start points must lie in its mapped ground; a run needs a
    world under its area (a sweep flies the simulator)."""
    import shapely

    from agent.area_source import resolve_area

    problems: list[str] = []
    mapped: dict[str, Any] = {}
    for r in runs:
        m = r.mission
        if m.area is None:
            continue
        if m.world is None:
            problems.append(
                f"run {r.run_id} ({r.method}): its area has no 'world:' under it; a sweep flies the simulator"
            )
            continue
        key = _ground_key(m)
        if key not in mapped:
            try:
                mapped[key] = resolve_area(m).geometry.mapped_m
            except ConfigError as exc:
                problems += [f"area {r.field_label}: {p}" for p in exc.problems]
                mapped[key] = None
        region, start = mapped[key], r.start_m
        if region is not None and start is not None and not region.covers(shapely.Point(start)):
            problems.append(
                f"run {r.run_id} ({r.method}, {r.field_label}): vehicle.start_m {list(start)} is outside the area"
            )
    return problems


def _check_fields(runs: list[PlannedRun], source: str) -> None:
    """Image fields are read once each: every run's start must lie in its field (or area)."""
    from agent.app.ground import build_world, load_field

    problems: list[str] = _check_areas(runs, source)
    fields: dict[str, Any] = {}
    for r in runs:
        if r.mission.area is not None:
            continue
        s = r.mission.field.synthetic
        if r.mission.field.image is None and s is not None:  # field everywhere in its rectangle
            start = r.start_m
            if start is not None and not (0.0 <= start[0] <= s.size_m[0] and 0.0 <= start[1] <= s.size_m[1]):
                problems.append(
                    f"run {r.run_id} ({r.method}, {r.field_label}): vehicle.start_m {list(start)} is outside the "
                    f"field, which spans x 0..{s.size_m[0]:g} m, y 0..{s.size_m[1]:g} m"
                )
            continue
        key = json.dumps(r.mission.field.model_dump(mode="json"), sort_keys=True)
        if key not in fields:
            try:
                fields[key] = load_field(r.mission)
            except ConfigError as exc:
                problems += [f"field {r.field_label}: {p}" for p in exc.problems]
                fields[key] = None
        field = fields[key]
        if field is None:
            continue
        start = r.start_m
        if start is None:
            try:
                build_world(r.mission, field=field)
            except ConfigError as exc:
                problems += [f"run {r.run_id} ({r.method}, {r.field_label}): {p}" for p in exc.problems]
        elif not bool(field.contains(np.asarray([start]))[0]):
            problems.append(
                f"run {r.run_id} ({r.method}, {r.field_label}): vehicle.start_m {list(start)} is outside the field"
            )
    if problems:
        raise ConfigError(problems[:50], source=source)
