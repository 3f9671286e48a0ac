"""The mission file: schema, the paper's defaults, and validation errors a user can act on.

A mission is YAML. Every key has a default taken from the paper, so an empty file (or no file)
is the default mission: a synthetic field flown with the receding-horizon planner.
Relative paths in a mission file are relative to the file's own folder.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)

PositiveFloat = Annotated[float, Field(gt=0)]


class ConfigError(ValueError):
    """A mission file that cannot be flown. ``problems`` lists one message per bad key."""

    def __init__(self, problems: list[str], *, source: str = "mission") -> None:
        self.problems = problems
        self.source = source
        lines = "\n".join(f"  - {p}" for p in problems)
        super().__init__(f"{source}: {len(problems)} problem(s):\n{lines}")


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


SYNTHETIC_WEED_DEFAULTS = {"n_patches": 12, "patch_radius_m": 3.0, "weed_density": 0.3}


class SyntheticFieldConfig(_Section):
    """The built-in field generator: crop rows plus clustered weed patches.

    ``regime`` (null: the settings below, today's field) names a weed layout whose settings
    scale with ``size_m`` (``sim.synthetic`` documents them). Beside a regime, ``n_patches``,
    ``patch_radius_m`` and ``weed_density`` are null unless given, and a value given replaces
    the regime's; without one, null means 12, 3.0 and 0.3.
    """

    seed: int = 0
    size_m: tuple[PositiveFloat, PositiveFloat] = (60.0, 40.0)
    gsd_m: PositiveFloat | None = None
    regime: Literal["patchy", "dispersed", "one_dominant", "sparse", "uniform"] | None = None
    n_patches: Annotated[int, Field(ge=0)] | None = None
    patch_radius_m: PositiveFloat | None = None
    weed_density: Annotated[float, Field(gt=0, le=1)] | None = None
    row_spacing_m: PositiveFloat = 0.5
    row_heading_deg: float = 0.0

    @model_validator(mode="after")
    def _weed_defaults(self) -> SyntheticFieldConfig:
        if self.regime is None:
            for key, value in SYNTHETIC_WEED_DEFAULTS.items():
                if getattr(self, key) is None:
                    object.__setattr__(self, key, value)
        return self

    def weed_overrides(self) -> dict[str, Any]:
        """The weed settings that replace the regime's: given explicitly and not null
        (without a regime: all three, defaults included)."""
        keys = SYNTHETIC_WEED_DEFAULTS
        if self.regime is not None:
            keys = {k: v for k, v in keys.items() if k in self.model_fields_set}
        return {k: getattr(self, k) for k in keys if getattr(self, k) is not None}

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # beside a regime, a weed setting not given is written as null (the regime's), so a
        # resolved mission file reads back as the same field
        data = handler(self)
        if self.regime is not None:
            given = self.weed_overrides()
            for key in SYNTHETIC_WEED_DEFAULTS:
                if key in data and key not in given:
                    data[key] = None
        return data

    @field_validator("size_m")
    @classmethod
    def _size_range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if max(v) > 2000.0:
            raise ValueError(f"each side must be at most 2000 m, got {list(v)}")
        if min(v) < 10.0:
            raise ValueError(f"each side must be at least 10 m, got {list(v)}")
        return v


class FieldConfig(_Section):
    """Either a WeedMap-style label image (``image`` + ``gsd_m``) or ``synthetic``.

    ``closing_m``: the closing kernel of the image's field mask, m; null: one row spacing of the
    image itself, measured in pixels (so it does not depend on ``gsd_m``).
    """

    image: Path | None = None
    gsd_m: PositiveFloat = 0.0104
    closing_m: PositiveFloat | None = None
    synthetic: SyntheticFieldConfig | None = None

    @model_validator(mode="after")
    def _one_source(self) -> FieldConfig:
        if self.image is not None and self.synthetic is not None:
            raise ValueError("give either 'image' or 'synthetic', not both")
        if self.image is None and self.synthetic is None:
            object.__setattr__(self, "synthetic", SyntheticFieldConfig())
        return self


class VehicleConfig(_Section):
    """``alt_m`` is the take-off altitude and, unless ``altitudes_m`` lists more, the only one;
    with ``altitudes_m`` the planner picks each waypoint's altitude from that list (``alt_m``
    must be one of them). Climbs and descents take ``climb_m_s``."""

    alt_m: PositiveFloat = 7.0
    altitudes_m: list[PositiveFloat] | None = None  # None: [alt_m]
    speed_m_s: PositiveFloat = 2.0
    climb_m_s: PositiveFloat = 1.0
    start_m: tuple[float, float] | None = None  # None: the centre of the field mask

    @field_validator("alt_m")
    @classmethod
    def _alt_range(cls, v: float) -> float:
        if v > 120.0:
            raise ValueError(f"must be at most 120 m, got {v}")
        return v

    @field_validator("altitudes_m")
    @classmethod
    def _altitudes(cls, v: list[float] | None) -> list[float] | None:
        if v is None:
            return v
        if not v:
            raise ValueError("expected at least one altitude, got an empty list (leave it out for [alt_m])")
        if len(set(v)) != len(v):
            raise ValueError(f"expected distinct altitudes, got {v}")
        if max(v) > 120.0:
            raise ValueError(f"every altitude must be at most 120 m, got {max(v)}")
        return sorted(v)

    @model_validator(mode="after")
    def _takeoff_is_a_level(self) -> VehicleConfig:
        if self.altitudes_m is not None and self.alt_m not in self.altitudes_m:
            raise ValueError(
                f"alt_m {self.alt_m} m (the take-off altitude) must be one of altitudes_m {self.altitudes_m}"
            )
        return self

    @property
    def levels_m(self) -> tuple[float, ...]:
        """The altitudes the vehicle may fly at, lowest first."""
        return tuple(self.altitudes_m) if self.altitudes_m is not None else (self.alt_m,)

    @property
    def inspect_alt_m(self) -> float:
        """The lowest altitude: the frames that see the most detail (the planner's tile size)."""
        return self.levels_m[0]


class NoiseModelConfig(_Section):
    """How a frame's noise grows with altitude h, as a scale r(h) on the GP's σn² (r = 1 at
    ``ref_alt_m``): ``linear``, r = 1 + slope·(h/h₀ − 1); ``saturating`` (Popović et al.),
    r = (1 − e^{−b·h}) / (1 − e^{−b·h₀}) with b = ``rate_per_m``."""

    kind: Literal["linear", "saturating"] = "linear"
    ref_alt_m: PositiveFloat = 7.0
    slope: Annotated[float, Field(ge=0, le=100)] = 1.0
    rate_per_m: Annotated[float, Field(gt=0, le=10)] = 0.05


class CameraConfig(_Section):
    fov_deg: float = 33.0
    # None: one pixel per ground-truth pixel at the lowest altitude; higher frames have as many
    # pixels over more ground, so their ground sample distance grows with the altitude
    resolution_px: Annotated[int, Field(ge=8, le=8192)] | None = None
    # samples a frame gives the GP: one per cell of a k x k split of the frame; None: 2 with the
    # weed objective (which side of a frame the weed is on), else 1 (the paper's one a frame)
    cells_per_side: Annotated[int, Field(ge=1, le=64)] | None = None
    noise_model: NoiseModelConfig = NoiseModelConfig()

    @field_validator("fov_deg")
    @classmethod
    def _fov_range(cls, v: float) -> float:
        if not 0.0 < v < 180.0:
            raise ValueError(f"must be in (0, 180) degrees, got {v}")
        return v


class NutsConfig(_Section):
    """NUTS refits: a cold chain adapts over ``num_warmup`` steps; later refits continue the last
    chain (its step size and mass matrix) after ``warm_warmup`` steps; ``summary`` of the samples.
    ``max_points`` caps the observations the sampler sees (an even subsample along the flight):
    each gradient costs O(N³), and the hyperparameters change little past a few hundred points."""

    num_warmup: Annotated[int, Field(ge=1)] = 200
    num_samples: Annotated[int, Field(ge=1)] = 100
    warm_warmup: Annotated[int, Field(ge=0)] = 10
    summary: Literal["mean", "median"] = "mean"
    max_tree_depth: Annotated[int, Field(ge=1, le=12)] = 8
    max_points: Annotated[int, Field(ge=10)] | None = None  # None: every observation; else an even subsample


class HyperConfig(_Section):
    """``map``: the posterior mode of the paper's model (Newton / L-BFGS); ``nuts``: the paper's sampler.

    ``background``: refits run in a worker while the loop keeps planning with the last
    hyperparameters, and are swapped in when ready.
    """

    method: Literal["map", "nuts"] = "map"
    max_iter: Annotated[int, Field(ge=1)] = 100
    # the MAP fit sees at most this many observations (an even subsample along the flight; None:
    # all): its cost grows as N³ and the hyperparameters change little past a few hundred points
    max_points: Annotated[int, Field(ge=10)] | None = 1000
    nuts: NutsConfig = NutsConfig()
    background: bool = False


class GPConfig(_Section):
    """``refit_schedule``: ``every`` refits the hyperparameters every ``refit_every`` frames (the
    paper); ``adaptive`` refits, at most every ``refit_every`` frames, when the frames have grown
    by ``refit_growth`` times since the last refit or when the observations since then surprise
    the current fit (their mean squared standardised residual, each clipped at 9, over
    ``refit_surprise``), and keeps the current factor when the new hyperparameters are within
    ``refit_tol`` (relative) of the old ones. ``sparse_update_budget_s``: the exact map goes
    sparse (inducing points) at the next refit once the median of its last updates takes longer
    than this, at once past twice it, whatever ``sparse_above`` says (None: by N alone)."""

    refit_every: Annotated[int, Field(ge=1)] = 10
    refit_schedule: Literal["every", "adaptive"] = "every"
    refit_growth: Annotated[float, Field(gt=1.0)] = 1.5
    refit_surprise: Annotated[float, Field(gt=1.0)] = 2.5
    refit_tol: Annotated[float, Field(ge=0.0)] = 0.05
    jitter: PositiveFloat = 1e-6
    grid_cells: Literal[32, 64, 128, 256] = 128
    sparse_above: Annotated[int, Field(ge=10)] | None = 1500  # None: always the exact GP
    sparse_update_budget_s: PositiveFloat | None = None
    hyper: HyperConfig = HyperConfig()


class QuadtreeConfig(_Section):
    max_depth: Annotated[int, Field(ge=1, le=10)] = 6
    min_leaf_m: PositiveFloat | None = None  # None: the camera footprint's side
    mean_tol: PositiveFloat = 0.02
    var_tol: PositiveFloat = 0.1


class RepresentationConfig(_Section):
    """``kind`` picks the representation; each kind's own section overrides its settings."""

    kind: Literal["quadtree", "voronoi", "wedgelet", "bsp_lse", "bsp_region", "hexagon"] = "quadtree"
    quadtree: QuadtreeConfig = QuadtreeConfig()
    voronoi: dict[str, Any] = {}
    wedgelet: dict[str, Any] = {}
    bsp_lse: dict[str, Any] = {}
    bsp_region: dict[str, Any] = {}
    hexagon: dict[str, Any] = {}
    fallback_samples: Annotated[int, Field(ge=0)] = 10
    fallback_cells_per_side: Annotated[int, Field(ge=2, le=64)] = 8


class LawnmowerConfig(_Section):
    overlap: Annotated[float, Field(ge=0, lt=1)] = 0.0


class WeedObjectiveConfig(_Section):
    """The weed-seeking objective (``agent.planning.weed_gain``): κ weighs the posterior std,
    ``floor`` values unseen ground per m², ``frame_s`` is what a frame costs beyond its flight."""

    kappa: Annotated[float, Field(ge=0, le=100)] = 0.1
    floor: Annotated[float, Field(ge=0, le=100)] = 0.01
    frame_s: Annotated[float, Field(gt=0, le=600)] = 0.5
    # a frame from above detection altitude gains survey_weight·A·(κ·σ + β) on ground no frame
    # has seen (it finds no weed, it tells the inspection where to look)
    survey_weight: Annotated[float, Field(ge=0, le=100)] = 1.0
    # neighbouring frames overlap by at least this much: twice how far from its waypoint a frame
    # may be taken, so no sliver is left between frames
    tile_overlap_m: Annotated[float, Field(ge=0, le=10)] = 0.1
    # the local step: route, the least-latency route over the open tiles (agent.planning.route);
    # paths, the best of the representation graph's receding-horizon paths
    local: Literal["route", "paths"] = "route"
    # with the route: a hop to one of its tiles is taken when it gains more than hop_margin times
    # the route's first tiles per second (null: never, the route decides)
    hop_margin: Annotated[float, Field(ge=1, le=100)] | None = 1.25


class PlannerConfig(_Section):
    # ipp: the receding-horizon planner; lawnmower, random and oracle: the baselines (the
    # oracle knows the simulator's ground truth and is refused over MAVLink)
    kind: Literal["ipp", "lawnmower", "oracle", "random"] = "ipp"
    # weed: expected weed newly seen per second (the default: it finds weed sooner in the sweeps);
    # paper: the paper's MI − λ_cost·length − λ_visit·revisit
    objective: Literal["paper", "weed"] = "weed"
    weed: WeedObjectiveConfig = WeedObjectiveConfig()
    horizon: Annotated[int, Field(ge=1, le=8)] = 4
    lambda_cost: Annotated[float, Field(ge=0)] = 0.15
    lambda_visit: Annotated[float, Field(ge=0)] = 400.0
    max_paths: Annotated[int, Field(ge=1)] = 20000
    candidate_spacing_m: PositiveFloat | None = None  # None: half the camera footprint's side
    lawnmower: LawnmowerConfig = LawnmowerConfig()


class MetricsConfig(_Section):
    rmse_points: Annotated[int, Field(ge=10, le=1_000_000)] = 5000
    # weed coverage counts a weed pixel once a frame from at or below this altitude has seen it
    # (higher frames inform the map but find no weed); None: the mission's lowest altitude
    detect_alt_m: PositiveFloat | None = None


class OriginConfig(_Section):
    """Where the field origin (field x = 0, y = 0) is on Earth: WGS84 degrees, altitude AMSL in m."""

    lat_deg: Annotated[float, Field(gt=-90, lt=90)]
    lon_deg: Annotated[float, Field(ge=-180, le=180)]
    alt_m: float = 0.0


class AutopilotConfig(_Section):
    """A MAVLink autopilot to fly (``connect`` null: the built-in simulator) and where the field is.

    ``placement: at_home`` puts the mission's start point (``vehicle.start_m``) at the vehicle's
    home position; ``placement: origin`` puts field (0, 0) at ``origin``. ``heading_deg`` is the
    compass bearing of the field's +y axis (0: x east, y north).
    """

    connect: str | None = None
    backend: Literal["pymavlink", "mavsdk"] = "pymavlink"
    system_id: Annotated[int, Field(ge=1, le=255)] = 1
    component_id: Annotated[int, Field(ge=0, le=255)] = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    signing_key_file: Path | None = None
    placement: Literal["at_home", "origin"] = "at_home"
    origin: OriginConfig | None = None
    heading_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0
    end_action: Literal["rtl", "land"] = "rtl"

    @model_validator(mode="after")
    def _placement(self) -> AutopilotConfig:
        if self.placement == "origin" and self.origin is None:
            raise ValueError("placement 'origin' needs 'origin: {lat_deg, lon_deg, alt_m}'")
        if self.placement == "at_home" and self.origin is not None:
            raise ValueError("'origin' is given but placement is 'at_home': set 'placement: origin' or drop 'origin'")
        return self


class FailsafeConfig(_Section):
    """What the agent does when things go wrong, whatever the backend.

    Link times are wall-clock seconds (a lost link has no vehicle clock); the geofence is the
    field polygon (``fence_polygon_m``, or the outline of the field) grown by ``geofence_margin_m``,
    with waypoints at the mission altitude inside ``[min_alt_m, max_alt_m]`` above home.
    """

    heartbeat_timeout_s: PositiveFloat = 3.0
    link_lost_give_up_s: PositiveFloat = 30.0
    on_pilot_override: Literal["resume", "end"] = "resume"
    battery_reserve_pct: Annotated[float, Field(ge=0, lt=100)] = 15.0
    geofence_margin_m: Annotated[float, Field(ge=0)] = 5.0
    min_alt_m: Annotated[float, Field(ge=0)] = 2.0
    max_alt_m: PositiveFloat = 30.0
    fence_polygon_m: list[tuple[float, float]] | None = None

    @field_validator("fence_polygon_m")
    @classmethod
    def _polygon(cls, v: list[tuple[float, float]] | None) -> list[tuple[float, float]] | None:
        if v is not None and len(v) < 3:
            raise ValueError(f"a polygon needs at least 3 [x, y] vertices, got {len(v)}")
        return v

    @model_validator(mode="after")
    def _alt_band(self) -> FailsafeConfig:
        if self.min_alt_m > self.max_alt_m:
            raise ValueError(f"min_alt_m {self.min_alt_m} is above max_alt_m {self.max_alt_m}")
        return self


class StopWhenConfig(_Section):
    """Ends a mission before its budget: ``mean_variance_below``, once the mean posterior variance
    over the field is at or below it (null: never). The weed objective also ends the mission when
    nothing is left unseen (``map complete``)."""

    mean_variance_below: Annotated[float, Field(gt=0, le=100)] | None = None


class MissionConfig(_Section):
    """A whole mission. ``source_dir`` is where relative paths were resolved from."""

    name: str = "default"
    seed: int = 0
    budget_s: PositiveFloat = 2400.0
    accounting: Literal["serial", "overlapped"] = "serial"
    stop_when: StopWhenConfig = StopWhenConfig()
    field: FieldConfig = FieldConfig()
    vehicle: VehicleConfig = VehicleConfig()
    camera: CameraConfig = CameraConfig()
    gp: GPConfig = GPConfig()
    representation: RepresentationConfig = RepresentationConfig()
    planner: PlannerConfig = PlannerConfig()
    metrics: MetricsConfig = MetricsConfig()
    autopilot: AutopilotConfig = AutopilotConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    output_dir: Path = Path("runs")

    @model_validator(mode="after")
    def _altitude_within_failsafe_limits(self) -> MissionConfig:
        f = self.failsafe
        key = "vehicle.alt_m" if self.vehicle.altitudes_m is None else "vehicle.altitudes_m"
        for alt in self.vehicle.levels_m:
            if not f.min_alt_m <= alt <= f.max_alt_m:
                raise ValueError(
                    f"{key}: {alt} m is outside failsafe altitude limits [{f.min_alt_m}, {f.max_alt_m}] m: "
                    "every waypoint there would be refused"
                )
        if len(self.vehicle.levels_m) > 1 and self.planner.kind == "ipp" and self.planner.objective != "weed":
            raise ValueError(
                f"vehicle.altitudes_m {list(self.vehicle.levels_m)}: planner.objective '{self.planner.objective}' "
                "plans at one altitude; choose altitudes with planner.objective 'weed', or give one altitude"
            )
        lowest_side_m = 2.0 * self.vehicle.inspect_alt_m * math.tan(math.radians(self.camera.fov_deg) / 2.0)
        if self.planner.weed.tile_overlap_m >= lowest_side_m:
            raise ValueError(
                f"planner.weed.tile_overlap_m {self.planner.weed.tile_overlap_m} m is not below the footprint side "
                f"{lowest_side_m:.2f} m at {self.vehicle.inspect_alt_m} m"
            )
        detect = self.metrics.detect_alt_m
        if detect is not None and detect < self.vehicle.inspect_alt_m:
            raise ValueError(
                f"metrics.detect_alt_m {detect} m is below the lowest altitude {self.vehicle.inspect_alt_m} m: "
                "no frame would find weed"
            )
        noise = self.camera.noise_model
        if noise.kind == "linear":
            for alt in self.vehicle.levels_m:
                if 1.0 + noise.slope * (alt / noise.ref_alt_m - 1.0) <= 0:
                    raise ValueError(
                        f"camera.noise_model: slope {noise.slope} gives a noise scale <= 0 at {alt} m "
                        f"(r = 1 + slope·(h/{noise.ref_alt_m} − 1)); use a smaller slope or a lower ref_alt_m"
                    )
        return self

    @property
    def cells_per_side(self) -> int:
        """Samples per side of a frame from the lowest altitude (``camera.cells_per_side``, or its
        default for the planner: 2 for the IPP with the weed objective, else 1)."""
        if self.camera.cells_per_side is not None:
            return self.camera.cells_per_side
        return 2 if self.planner.kind == "ipp" and self.planner.objective == "weed" else 1

    @property
    def detect_alt_m(self) -> float:
        """The highest altitude whose frames find weed (``metrics.detect_alt_m`` or the lowest level)."""
        return self.metrics.detect_alt_m if self.metrics.detect_alt_m is not None else self.vehicle.inspect_alt_m

    def to_yaml(self) -> str:
        """The mission as resolved: every key, defaults included, paths absolute."""
        data = self.model_dump(mode="json")
        return yaml.safe_dump(data, sort_keys=False)

    def identity_hash(self) -> str:
        """What makes two flights one mission: the hash of the resolved mission less what may
        change from one battery to the next (the budget, the run directory, the connection)."""
        data = self.model_dump(mode="json", exclude=set(FLIGHT_KEYS))
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


FLIGHT_KEYS = ("budget_s", "output_dir", "autopilot")


def _describe(error: dict[str, Any]) -> str:
    loc = ".".join(str(p) for p in error["loc"] if not str(p).startswith("function-after"))
    kind = error["type"]
    value = error.get("input")
    if kind == "extra_forbidden":
        parent, _, key = loc.rpartition(".")
        model: type[BaseModel] = MissionConfig
        for part in parent.split(".") if parent else []:
            annotation = model.model_fields[part].annotation
            candidates = [a for a in getattr(annotation, "__args__", (annotation,)) if isinstance(a, type)]
            model = next(c for c in candidates if issubclass(c, BaseModel))
        allowed = ", ".join(model.model_fields)
        where = f" in '{parent}'" if parent else ""
        return f"unknown key '{key}'{where}; allowed keys: {allowed}"
    shown = repr(value) if not isinstance(value, dict) else "a mapping"
    message = error["msg"].removeprefix("Value error, ")
    return f"{loc or '(top level)'}: {shown} is not allowed: {message}"


M = TypeVar("M", bound=BaseModel)


def validate_mapping(
    model: type[M], data: Any, *, source: str, what: str, describe: Callable[[dict[str, Any]], str]
) -> M:
    """``data`` (parsed YAML) validated as ``model``; ``ConfigError`` with one ``describe``d line
    per problem, or one saying that ``what`` must be a mapping."""
    if not isinstance(data, dict):
        raise ConfigError([f"{what} must hold a mapping of keys, got {type(data).__name__}"], source=source)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError([describe(e) for e in exc.errors()], source=source) from None  # type: ignore[arg-type]


def parse_mission(data: Any, *, source: str = "mission", base_dir: Path | None = None) -> MissionConfig:
    """Validate a mission given as parsed YAML. Raises ``ConfigError`` naming each bad key."""
    mission = validate_mapping(
        MissionConfig, {} if data is None else data, source=source, what="the file", describe=_describe
    )
    base = base_dir if base_dir is not None else Path.cwd()
    updates: dict[str, Any] = {}
    if mission.field.image is not None:
        image = mission.field.image if mission.field.image.is_absolute() else base / mission.field.image
        updates["field"] = mission.field.model_copy(update={"image": image.resolve()})
    if not mission.output_dir.is_absolute():
        updates["output_dir"] = (Path.cwd() / mission.output_dir).resolve()
    key = mission.autopilot.signing_key_file
    if key is not None and not key.is_absolute():
        updates["autopilot"] = mission.autopilot.model_copy(update={"signing_key_file": (base / key).resolve()})
    return mission.model_copy(update=updates)


def read_yaml(path: Path) -> Any:
    """The parsed YAML of a file; ``ConfigError`` for a missing file, bad YAML or binary data."""
    if not path.is_file():
        raise ConfigError([f"no such file: {path}"], source=str(path))
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError([f"not valid YAML{where}: {problem}"], source=str(path)) from None
    except UnicodeDecodeError:
        raise ConfigError(["not a text file"], source=str(path)) from None


def load_mission(path: str | Path | None = None) -> MissionConfig:
    """Read and validate a mission file; ``None`` gives the default mission."""
    if path is None:
        return parse_mission({}, source="default mission")
    p = Path(path)
    return parse_mission(read_yaml(p), source=str(p), base_dir=p.parent.resolve())
