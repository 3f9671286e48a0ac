"""The mission file: schema, the paper's defaults, and validation errors a user can act on.

A mission is YAML. Every key has a default taken from the paper, so an empty file (or no file)
is the default mission: a synthetic field flown with the receding-horizon planner.
Relative paths in a mission file are relative to the file's own folder.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import yaml
from pydantic import (
    AfterValidator,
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
Seed = Annotated[int, Field(ge=0, le=2**32 - 1)]  # numpy's seed range
FieldMetres = Annotated[float, Field(ge=-10_000, le=10_000)]  # a coordinate in the field frame
MIN_MARGIN_M = 0.001  # a margin grows a polygon: none, or at least a millimetre (geometry cannot grow by less)


def _margin(value: float) -> float:
    if 0 < value < MIN_MARGIN_M:
        raise ValueError(f"expected 0 (no margin) or at least {MIN_MARGIN_M} m, got {value!r}")
    return value


MarginM = Annotated[float, Field(ge=0, le=100), AfterValidator(_margin)]  # a polygon's growth, metres

MAX_FIELD_SIDE_M = 2000.0  # a field's longer side, image or synthetic
MIN_FIELD_SIDE_M = 10.0  # ... and its shorter side
MAX_ALT_M = 120.0  # the usual legal ceiling above ground
MAX_MEMORY_MB = 1_000_000.0  # gp.max_memory_mb: a terabyte
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"  # a mission name is part of a file name
MAX_MISSION_FILE_BYTES = 1_000_000  # a mission file is a few KB; larger is not a mission
MAX_YAML_NODES = 100_000  # a mission file's nodes with every alias expanded (a few hundred in practice)


def polygon_area_m2(vertices: list[tuple[float, float]] | tuple[tuple[float, float], ...]) -> float:
    """The area a polygon's vertices (in order, either winding) enclose, m² (the shoelace formula)."""
    n = len(vertices)
    twice = sum(vertices[i][0] * vertices[(i + 1) % n][1] - vertices[(i + 1) % n][0] * vertices[i][1] for i in range(n))
    return abs(twice) / 2.0


class ConfigError(ValueError):
    """A mission file that cannot be flown. ``problems`` lists one message per bad key."""

    def __init__(self, problems: list[str], *, source: str = "mission") -> None:
        self.problems = problems
        self.source = source
        lines = "\n".join(f"  - {p}" for p in problems)
        super().__init__(f"{source}: {len(problems)} problem(s):\n{lines}")


class _Section(BaseModel):
    # NaN and infinity are refused everywhere: a non-finite value would switch a check off
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


SYNTHETIC_WEED_DEFAULTS = {"n_patches": 12, "patch_radius_m": 3.0, "weed_density": 0.3}


class SyntheticFieldConfig(_Section):
    """The built-in field generator: crop rows plus clustered weed patches.

    ``regime`` (null: the settings below, today's field) names a weed layout whose settings
    scale with ``size_m`` (``sim.synthetic`` documents them). Beside a regime, ``n_patches``,
    ``patch_radius_m`` and ``weed_density`` are null unless given, and a value given replaces
    the regime's; without one, null means 12, 3.0 and 0.3.
    """

    seed: Seed = 0
    size_m: tuple[PositiveFloat, PositiveFloat] = (60.0, 40.0)
    gsd_m: Annotated[float, Field(ge=0.001, le=1.0)] | None = None
    regime: Literal["patchy", "dispersed", "one_dominant", "sparse", "uniform"] | None = None
    n_patches: Annotated[int, Field(ge=0, le=1000)] | None = None
    patch_radius_m: Annotated[float, Field(gt=0, le=200)] | None = None
    weed_density: Annotated[float, Field(gt=0, le=1)] | None = None
    row_spacing_m: Annotated[float, Field(ge=0.1, le=20)] = 0.5
    row_heading_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0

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
        if max(v) > MAX_FIELD_SIDE_M:
            raise ValueError(f"each side must be at most {MAX_FIELD_SIDE_M:g} m, got {list(v)}")
        if min(v) < MIN_FIELD_SIDE_M:
            raise ValueError(f"each side must be at least {MIN_FIELD_SIDE_M:g} m, got {list(v)}")
        return v


class FieldConfig(_Section):
    """Either a WeedMap-style label image (``image`` + ``gsd_m``) or ``synthetic``.

    ``closing_m``: the closing kernel of the image's field mask, m; null: one row spacing of the
    image itself, measured in pixels (so it does not depend on ``gsd_m``).
    """

    image: Path | None = None
    gsd_m: Annotated[float, Field(ge=0.001, le=1.0)] = 0.0104
    closing_m: Annotated[float, Field(gt=0, le=50)] | None = None
    synthetic: SyntheticFieldConfig | None = None

    @model_validator(mode="after")
    def _one_source(self) -> FieldConfig:
        if self.image is not None and self.synthetic is not None:
            raise ValueError("give either 'image' or 'synthetic', not both")
        if self.image is None and self.synthetic is None:
            object.__setattr__(self, "synthetic", SyntheticFieldConfig())
        return self


Latitude = Annotated[float, Field(gt=-90, lt=90)]
Longitude = Annotated[float, Field(ge=-180, le=180)]
AREA_FILE_KINDS = ".geojson, .json, .kml, .kmz, .shp, .zip (a zipped Shapefile), .plan (QGroundControl)"
MAX_AREA_VERTICES = 5000


def _inline_ring(v: list[tuple[float, float]] | None) -> list[tuple[float, float]] | None:
    if v is not None and not 3 <= len(v) <= MAX_AREA_VERTICES:
        raise ValueError(f"a polygon needs at least 3 (and at most {MAX_AREA_VERTICES}) vertices, got {len(v)}")
    return v


class CircleConfig(_Section):
    """A round no-fly zone: its centre in WGS84 degrees, its radius in metres."""

    lat_deg: Latitude
    lon_deg: Longitude
    radius_m: Annotated[float, Field(gt=0, le=5000)]


class ExclusionConfig(_Section):
    """One no-fly zone inside the area: ``file`` (with ``feature`` where it holds several), inline
    ``vertices_latlon_deg`` ([lat, lon] pairs), ``vertices_m`` (field metres) or a ``circle``;
    grown by ``margin_m`` (null: the area's ``exclusion_margin_m``)."""

    file: Path | None = None
    feature: str | int | None = None
    vertices_latlon_deg: list[tuple[Latitude, Longitude]] | None = None
    vertices_m: list[tuple[FieldMetres, FieldMetres]] | None = None
    circle: CircleConfig | None = None
    margin_m: MarginM | None = None

    _rings = field_validator("vertices_latlon_deg", "vertices_m")(_inline_ring)

    @model_validator(mode="after")
    def _one_source(self) -> ExclusionConfig:
        given = [k for k in ("file", "vertices_latlon_deg", "vertices_m", "circle") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "a no-fly zone takes exactly one of 'file', 'vertices_latlon_deg', 'vertices_m' or 'circle', "
                f"got {given or 'none'}"
            )
        if self.feature is not None and self.file is None:
            raise ValueError("'feature' picks a feature of 'file': give 'file' too")
        return self


class AreaConfig(_Section):
    """The ground to map: a grower's boundary from ``file`` (GeoJSON, KML, KMZ, Shapefile, a zipped
    Shapefile or a QGroundControl ``.plan``: its survey polygon, else its inclusion geofence), with
    ``feature`` (name, id or index) where the file holds several, or inline ``vertices_latlon_deg``
    ([lat, lon] pairs) or ``vertices_m`` (field metres, placed on Earth by the ``autopilot``
    section); less the no-fly ``exclusions`` (and a ``.plan``'s own exclusion polygons and
    circles), each grown by its margin.

    The field frame is a tangent plane at the boundary's centroid with +x along its dominant edge
    (``heading_deg`` null) or +y at compass bearing ``heading_deg``, shifted so the boundary's
    bounding box starts at (0, 0). The vehicle takes off at ``takeoff_latlon_deg``, else at
    ``vehicle.start_m``, else at a ``.plan``'s planned home, else at the area's centre.
    ``make_valid``: repair a self-intersecting boundary (shapely's ``make_valid``, the largest
    part kept) instead of refusing it.
    """

    file: Path | None = None
    feature: str | int | None = None
    vertices_latlon_deg: list[tuple[Latitude, Longitude]] | None = None
    vertices_m: list[tuple[FieldMetres, FieldMetres]] | None = None
    exclusions: list[ExclusionConfig] = []
    exclusion_margin_m: MarginM = 2.0
    heading_deg: Annotated[float, Field(ge=-360, le=360)] | None = None
    takeoff_latlon_deg: tuple[Latitude, Longitude] | None = None
    make_valid: bool = False

    _rings = field_validator("vertices_latlon_deg", "vertices_m")(_inline_ring)

    @field_validator("exclusions")
    @classmethod
    def _few_exclusions(cls, v: list[ExclusionConfig]) -> list[ExclusionConfig]:
        if len(v) > 200:
            raise ValueError(f"at most 200 no-fly zones, got {len(v)}")
        return v

    @model_validator(mode="after")
    def _one_source(self) -> AreaConfig:
        given = [k for k in ("file", "vertices_latlon_deg", "vertices_m") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "the area takes exactly one of 'file' (" + AREA_FILE_KINDS + "), 'vertices_latlon_deg' or "
                f"'vertices_m', got {given or 'none'}"
            )
        if self.feature is not None and self.file is None:
            raise ValueError("'feature' picks a feature of 'file': give 'file' too")
        if self.vertices_m is not None and self.heading_deg is not None:
            raise ValueError("'vertices_m' are in the mission's own field frame: its heading is autopilot.heading_deg")
        if self.vertices_m is not None and self.takeoff_latlon_deg is not None:
            raise ValueError(
                "'takeoff_latlon_deg' needs the area in WGS84 (file or vertices_latlon_deg); with vertices_m give "
                "vehicle.start_m"
            )
        return self


class WorldSyntheticConfig(SyntheticFieldConfig):
    """The generator under an area: ``size_m`` null is the area's bounding box."""

    size_m: tuple[PositiveFloat, PositiveFloat] | None = None  # type: ignore[assignment]

    @field_validator("size_m")
    @classmethod
    def _size_range(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:  # type: ignore[override]
        return None if v is None else SyntheticFieldConfig._size_range(v)


class WorldConfig(_Section):
    """The simulator's ground truth placed under the area: a label ``image`` (with its ``gsd_m``)
    or the ``synthetic`` generator (null size: the area's bounding box, filled inside its
    polygon). The world's centre lies at ``centre_m`` in the area's field frame (null: the centre
    of the area's bounding box), turned counter-clockwise by ``rotation_deg``; where the world has
    no pixels the ground is bare. Only a mission with a world has ground-truth figures."""

    image: Path | None = None
    gsd_m: Annotated[float, Field(ge=0.001, le=1.0)] = 0.0104
    closing_m: Annotated[float, Field(gt=0, le=50)] | None = None
    synthetic: WorldSyntheticConfig | None = None
    centre_m: tuple[FieldMetres, FieldMetres] | None = None
    rotation_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0

    @model_validator(mode="after")
    def _one_source(self) -> WorldConfig:
        if (self.image is None) == (self.synthetic is None):
            raise ValueError("the world takes exactly one of 'image' (a label image) or 'synthetic'")
        return self


class VehicleConfig(_Section):
    """``alt_m`` is the take-off altitude and, unless ``altitudes_m`` lists more, the only one;
    with ``altitudes_m`` the planner picks each waypoint's altitude from that list (``alt_m``
    must be one of them). Climbs and descents take ``climb_m_s``."""

    alt_m: PositiveFloat = 7.0
    altitudes_m: list[PositiveFloat] | None = None  # None: [alt_m]
    speed_m_s: Annotated[float, Field(gt=0, le=30)] = 2.0
    climb_m_s: Annotated[float, Field(gt=0, le=10)] = 1.0
    start_m: tuple[FieldMetres, FieldMetres] | None = None  # None: the centre of the field mask

    @field_validator("alt_m")
    @classmethod
    def _alt_range(cls, v: float) -> float:
        if v > MAX_ALT_M:
            raise ValueError(f"must be at most {MAX_ALT_M:g} m, got {v}")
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
        if max(v) > MAX_ALT_M:
            raise ValueError(f"every altitude must be at most {MAX_ALT_M:g} m, got {max(v)}")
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
    ref_alt_m: Annotated[float, Field(gt=0, le=MAX_ALT_M)] = 7.0
    slope: Annotated[float, Field(ge=0, le=100)] = 1.0
    rate_per_m: Annotated[float, Field(gt=0, le=10)] = 0.05


class ExgConfig(_Section):
    """``camera.segmentation: exg``: vegetation by Excess Green and Otsu, weeds off the crop rows
    spaced ``row_spacing_m``; a frame whose row band is less than ``min_row_cover`` (0..1)
    vegetation shows no rows and all its vegetation counts as weed."""

    row_spacing_m: Annotated[float, Field(ge=0.05, le=5.0)] = 0.5
    min_row_cover: Annotated[float, Field(ge=0.0, le=1.0)] = 0.25


class OnnxSegConfig(_Section):
    """``camera.segmentation: onnx``: a segmentation network (``model``, an .onnx file) run with
    onnxruntime; input 1 x 3 x H x W float RGB in [0, 1] less ``mean_rgb`` over ``std_rgb``;
    weed where class ``weed_class`` scores highest (C >= 2 outputs) or above ``threshold`` (one)."""

    model: Path
    input_name: str | None = None  # None: the model's first input
    output_name: str | None = None  # None: the model's first output
    weed_class: Annotated[int, Field(ge=0, le=255)] = 1
    threshold: Annotated[float, Field(gt=0, lt=1)] = 0.5
    mean_rgb: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std_rgb: tuple[PositiveFloat, PositiveFloat, PositiveFloat] = (1.0, 1.0, 1.0)


class IntrinsicsConfig(_Section):
    """A calibrated pinhole camera: focal lengths and principal point in pixels, for frames of
    ``width_px`` x ``height_px`` (scaled to the size the camera delivers)."""

    fx_px: PositiveFloat
    fy_px: PositiveFloat
    cx_px: Annotated[float, Field(ge=0)]
    cy_px: Annotated[float, Field(ge=0)]
    width_px: Annotated[int, Field(ge=8, le=20000)]
    height_px: Annotated[int, Field(ge=8, le=20000)]


class MavlinkCameraConfig(_Section):
    """``camera.kind: mavlink``: a MAVLink camera (protocol v2) reached on ``connect`` (an
    endpoint as ``autopilot.connect`` takes), as component ``target_component`` of system
    ``target_system``; its images read from the path its file URL names (the file's name under
    ``image_root`` where its storage is mounted elsewhere) or fetched over http(s)."""

    connect: str
    target_system: Annotated[int, Field(ge=1, le=255)] = 1
    target_component: Annotated[int, Field(ge=0, le=255)] = 100  # MAV_COMP_ID_CAMERA
    image_root: Path | None = None


class CameraConfig(_Section):
    """``kind``: ``simulated`` (the orthomosaic camera over the simulator's field, posed by the
    telemetry); ``opencv`` (``device``: a V4L2/USB/CSI index or path, a stream URL or a GStreamer
    pipeline ending in appsink); ``folder`` (images another process writes into ``folder``);
    ``mavlink`` (a camera on the vehicle's MAVLink network, see ``mavlink``). A
    real camera's frame is placed by the pose at exposure and ``intrinsics`` (or ``fov_deg``
    across the image's width); frames tilted beyond ``max_tilt_deg`` are skipped, and a camera
    that gives no frame within ``capture_timeout_s`` leaves a gap in the log, not a hang."""

    kind: Literal["simulated", "opencv", "folder", "mavlink"] = "simulated"
    device: int | str | None = None
    folder: Path | None = None
    capture_timeout_s: Annotated[float, Field(ge=0.1, le=9.0)] = 5.0
    # captures in a row that give no frame (the camera silent, its files unreadable, the model
    # failing) before the mission ends and the vehicle comes home ("camera failed")
    max_failed_frames: Annotated[int, Field(ge=1, le=1000)] = 10
    max_tilt_deg: Annotated[float, Field(ge=0, le=45)] = 15.0
    intrinsics: IntrinsicsConfig | None = None
    mavlink: MavlinkCameraConfig | None = None
    fov_deg: float = 33.0
    # None: one pixel per ground-truth pixel at the lowest altitude; higher frames have as many
    # pixels over more ground, so their ground sample distance grows with the altitude
    resolution_px: Annotated[int, Field(ge=8, le=8192)] | None = None
    # samples a frame gives the GP: one per cell of a k x k split of the frame; None: 2 with the
    # weed objective (which side of a frame the weed is on), else 1 (the paper's one a frame)
    cells_per_side: Annotated[int, Field(ge=1, le=64)] | None = None
    noise_model: NoiseModelConfig = NoiseModelConfig()
    # how a frame becomes weed pixels: labels (the simulator's colour classes, WeedMap ground
    # truth), exg (real RGB: Excess Green off the crop rows), onnx (real RGB: a network)
    segmentation: Literal["labels", "exg", "onnx"] = "labels"
    exg: ExgConfig = ExgConfig()
    onnx: OnnxSegConfig | None = None

    @model_validator(mode="after")
    def _segmentation(self) -> CameraConfig:
        if self.segmentation == "onnx" and self.onnx is None:
            raise ValueError("segmentation 'onnx' needs 'onnx: {model: PATH.onnx}'")
        if self.kind == "opencv" and self.device is None:
            raise ValueError("kind 'opencv' needs 'device': 0, '/dev/video0', 'rtsp://...' or a GStreamer pipeline")
        if self.kind == "folder" and self.folder is None:
            raise ValueError("kind 'folder' needs 'folder': the directory the camera writes its images into")
        if self.kind == "mavlink" and self.mavlink is None:
            raise ValueError("kind 'mavlink' needs 'mavlink: {connect: udpin:0.0.0.0:14560}' (the camera's endpoint)")
        return self

    @field_validator("fov_deg")
    @classmethod
    def _fov_range(cls, v: float) -> float:
        # wider, and a frame's footprint (2·h·tan(fov/2)) grows without bound
        if not 1.0 <= v <= 120.0:
            raise ValueError(f"must be in [1, 120] degrees, got {v}")
        return v


class NutsConfig(_Section):
    """NUTS refits: a cold chain adapts over ``num_warmup`` steps; later refits continue the last
    chain (its step size and mass matrix) after ``warm_warmup`` steps and draw ``num_samples``;
    ``summary`` of the samples (a warm refit's: its own and those of the recent refits, and the
    last estimate is kept while the new one is within 5 % of it, ``agent.mapping.nuts``).
    ``max_points`` caps the observations the sampler sees (an even subsample along the flight):
    each gradient costs O(N³). The defaults fly NUTS every 10 frames in the loop for less of the
    budget than MAP refits (docs/performance.md)."""

    num_warmup: Annotated[int, Field(ge=1, le=10_000)] = 200
    num_samples: Annotated[int, Field(ge=1, le=10_000)] = 8
    warm_warmup: Annotated[int, Field(ge=0, le=10_000)] = 0
    summary: Literal["mean", "median"] = "mean"
    max_tree_depth: Annotated[int, Field(ge=1, le=12)] = 8
    # None: every observation; else a subsample: ``subset`` time (evenly along the flight) or
    # spread (farthest points)
    max_points: Annotated[int, Field(ge=10, le=100_000)] | None = 150
    subset: Literal["time", "spread"] = "time"
    # a warm refit pools the samples of the recent refits that saw at least (1 - pool_lag) of the
    # observations, at most pool_max of them; the last estimate is kept while the new one is
    # within hold_tol (relative) of it in every hyperparameter
    pool_lag: Annotated[float, Field(ge=0, le=1)] = 0.2
    pool_max: Annotated[int, Field(ge=1, le=100_000)] = 200
    hold_tol: Annotated[float, Field(ge=0, le=1)] = 0.05


class HyperConfig(_Section):
    """``map``: the posterior mode of the paper's model (Newton / L-BFGS); ``nuts``: the paper's sampler.

    ``background``: refits run in a worker while the loop keeps planning with the last
    hyperparameters, and are swapped in when ready.
    """

    method: Literal["map", "nuts"] = "map"
    max_iter: Annotated[int, Field(ge=1, le=10_000)] = 100
    # the MAP fit sees at most this many observations (an even subsample along the flight; None:
    # all): its cost grows as N³ and the hyperparameters change little past a few hundred points
    max_points: Annotated[int, Field(ge=10, le=100_000)] | None = 1000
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
    than this, at once past twice it, whatever ``sparse_above`` says (None: by N alone).
    ``sparse_refit_growth``: once the map is sparse, a refit is due only when the frames have
    also grown by this factor since the last refit (a sparse refactorisation costs
    O(n·m² + m²·M), so refits every ``refit_every`` frames made a battery's cost grow with the
    batteries before it; 1: the schedule alone). ``sparse_by_cost``: at a refit, the exact map
    also goes sparse once a sparse map would cost less per frame, by the operation counts of a
    step's update and of the refits amortised over their schedules (the exact map refactorised
    every ``refit_every`` frames, the sparse one as its frames grow by ``sparse_refit_growth``);
    off by default, so the paper's field keeps the exact map up to ``sparse_above``.
    ``sparse_spacing_per_lengthscale``: the sparse map's inducing points lie on the grid's
    lattice at most this many lengthscales apart (the stride rounds down to whole cells).
    ``max_memory_mb``: the memory the agent keeps to, MB (10⁶ bytes; None: no cap; ``run
    --max-memory`` overrides it): the map goes sparse sooner (once its exact map's next refit
    would pass what the rest of the process leaves) on a lattice coarse enough to fit; not part
    of the mission's identity, so each battery may have its own."""

    refit_every: Annotated[int, Field(ge=1, le=100_000)] = 10
    refit_schedule: Literal["every", "adaptive"] = "every"
    refit_growth: Annotated[float, Field(gt=1.0, le=100)] = 1.5
    refit_surprise: Annotated[float, Field(gt=1.0, le=100)] = 2.5
    refit_tol: Annotated[float, Field(ge=0.0, le=10)] = 0.05
    jitter: Annotated[float, Field(gt=0, le=1)] = 1e-6
    grid_cells: Literal[32, 64, 128, 256] = 128
    sparse_above: Annotated[int, Field(ge=10, le=100_000)] | None = 1500  # None: always the exact GP
    sparse_update_budget_s: Annotated[float, Field(gt=0, le=10)] | None = None
    sparse_refit_growth: Annotated[float, Field(ge=1.0, le=100)] = 1.5
    sparse_by_cost: bool = False
    sparse_spacing_per_lengthscale: Annotated[float, Field(gt=0.05, le=2.0)] = 0.5
    max_memory_mb: Annotated[float, Field(gt=0, le=MAX_MEMORY_MB)] | None = None
    hyper: HyperConfig = HyperConfig()


class QuadtreeConfig(_Section):
    max_depth: Annotated[int, Field(ge=1, le=10)] = 6
    min_leaf_m: Annotated[float, Field(gt=0, le=MAX_FIELD_SIDE_M)] | None = None  # None: the camera footprint's side
    mean_tol: Annotated[float, Field(gt=0, le=1)] = 0.02
    var_tol: Annotated[float, Field(gt=0, le=100)] = 0.1


class RepresentationConfig(_Section):
    """``kind`` picks the representation; each kind's own section overrides its settings."""

    kind: Literal["quadtree", "voronoi", "wedgelet", "bsp_lse", "bsp_region", "hexagon"] = "quadtree"
    quadtree: QuadtreeConfig = QuadtreeConfig()
    voronoi: dict[str, Any] = {}
    wedgelet: dict[str, Any] = {}
    bsp_lse: dict[str, Any] = {}
    bsp_region: dict[str, Any] = {}
    hexagon: dict[str, Any] = {}
    fallback_samples: Annotated[int, Field(ge=0, le=100_000)] = 10
    fallback_cells_per_side: Annotated[int, Field(ge=2, le=64)] = 8


class LawnmowerConfig(_Section):
    overlap: Annotated[float, Field(ge=0, lt=1)] = 0.0


class WeedObjectiveConfig(_Section):
    """The weed-seeking objective (``agent.planning.weed_gain``): κ weighs the posterior std,
    ``floor`` values unseen ground per m², ``frame_s`` is what a frame costs beyond its flight."""

    kappa: Annotated[float, Field(ge=0, le=100)] = 0.1
    floor: Annotated[float, Field(ge=0, le=100)] = 0.01
    frame_s: Annotated[float, Field(gt=0, le=600)] = 0.5
    # a frame from above detection altitude gains survey_weight·s·A·(κ·σ + β) on ground no frame
    # has seen (it finds no weed, it tells the inspection where to look); s, the share of the
    # unseen ground the budget left cannot frame from the lowest altitude, is 0 where it can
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
    lambda_cost: Annotated[float, Field(ge=0, le=1000)] = 0.15
    lambda_visit: Annotated[float, Field(ge=0, le=1_000_000)] = 400.0
    max_paths: Annotated[int, Field(ge=1, le=1_000_000)] = 20000
    # None: half the camera footprint's side
    candidate_spacing_m: Annotated[float, Field(ge=0.1, le=MAX_FIELD_SIDE_M)] | None = None
    lawnmower: LawnmowerConfig = LawnmowerConfig()


class MetricsConfig(_Section):
    rmse_points: Annotated[int, Field(ge=10, le=1_000_000)] = 5000
    # weed coverage counts a weed pixel once a frame from at or below this altitude has seen it
    # (higher frames inform the map but find no weed); None: the mission's lowest altitude
    detect_alt_m: Annotated[float, Field(gt=0, le=MAX_ALT_M)] | None = None


class OriginConfig(_Section):
    """Where the field origin (field x = 0, y = 0) is on Earth: WGS84 degrees, altitude AMSL in m."""

    lat_deg: Annotated[float, Field(gt=-90, lt=90)]
    lon_deg: Annotated[float, Field(ge=-180, le=180)]
    alt_m: Annotated[float, Field(ge=-500, le=9000)] = 0.0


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
    # the autopilot to fly; null: the first autopilot that answers the agent's requests
    target_system: Annotated[int, Field(ge=1, le=255)] | None = None
    target_component: Annotated[int, Field(ge=1, le=255)] | None = None  # null: any component of target_system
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
        if self.target_component is not None and self.target_system is None:
            raise ValueError("'target_component' needs 'target_system' (the component of which system?)")
        return self


class FailsafeConfig(_Section):
    """What the agent does when things go wrong, whatever the backend.

    Link times are wall-clock seconds (a lost link has no vehicle clock); the geofence is the
    field polygon (``fence_polygon_m``, or the outline of the field) grown by ``geofence_margin_m``,
    with waypoints at the mission altitude inside ``[min_alt_m, max_alt_m]`` above home.
    """

    heartbeat_timeout_s: Annotated[float, Field(ge=0.1, le=60)] = 3.0
    link_lost_give_up_s: Annotated[float, Field(ge=0.1, le=600)] = 30.0
    on_pilot_override: Literal["resume", "end"] = "resume"
    battery_reserve_pct: Annotated[float, Field(ge=0, lt=100)] = 15.0
    geofence_margin_m: MarginM = 5.0
    min_alt_m: Annotated[float, Field(ge=0, le=MAX_ALT_M)] = 2.0
    max_alt_m: Annotated[float, Field(gt=0, le=MAX_ALT_M)] = 30.0
    fence_polygon_m: list[tuple[FieldMetres, FieldMetres]] | None = None
    # refuse to take off over MAVLink unless the autopilot's own failsafes cover a dead agent
    # (heartbeat loss, battery, fence: agent.autopilot.failsafe_params); false: warn only
    require_autopilot_failsafes: bool = False
    # over MAVLink, before take-off: give the autopilot the geofence as its own fence (mission
    # protocol, MAV_MISSION_TYPE_FENCE), read it back and check FENCE_ENABLE/FENCE_TYPE/FENCE_ACTION
    # (PX4: GF_ACTION); refused, different or not enabled warns, or refuses with the key above
    upload_fence: bool = False

    @field_validator("fence_polygon_m")
    @classmethod
    def _polygon(cls, v: list[tuple[float, float]] | None) -> list[tuple[float, float]] | None:
        if v is None:
            return v
        if not 3 <= len(v) <= 1000:
            raise ValueError(f"a polygon needs at least 3 (and at most 1000) [x, y] vertices, got {len(v)}")
        area_m2 = polygon_area_m2(v)
        if area_m2 < 1.0:
            raise ValueError(f"the polygon encloses {area_m2:.3g} m², expected at least 1 m² (vertices in order)")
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


class ExportConfig(_Section):
    """The GIS products of a run (``weedmap-agent export``): treatment zones are the ground whose
    mapped weed fraction is above ``treat_above``, grown by ``buffer_m`` and kept inside the field,
    zones under ``min_zone_area_m2`` dropped; ``pixel_m`` is the GeoTIFFs' pixel (null: the map's
    grid cell). ``treat_share`` (null: off) lowers the threshold, never above ``treat_above``, to
    the largest whose zones hold that share of the weed the map holds (``agent.export.threshold``).
    ``zones_from``: ``frames`` draws the zones from the frames' own weed share of each cell where
    they looked and the GP's mean elsewhere (``agent.compute.seen_shares``); ``map`` from the
    GP's mean alone (for a segmentation not to be trusted cell by cell)."""

    treat_above: Annotated[float, Field(ge=0, lt=1)] = 0.05
    zones_from: Literal["frames", "map"] = "frames"
    treat_share: Annotated[float, Field(gt=0, le=1)] | None = None
    buffer_m: Annotated[float, Field(ge=0, le=50)] = 0.5
    min_zone_area_m2: Annotated[float, Field(ge=0, le=100_000)] = 1.0
    pixel_m: Annotated[float, Field(ge=0.01, le=100)] | None = None

    @property
    def zones_from_frames(self) -> bool:
        """Whether the zones are drawn from the frames' own weed shares where they looked."""
        return self.zones_from == "frames"


class MissionConfig(_Section):
    """A whole mission. ``source_dir`` is where relative paths were resolved from."""

    name: str = "default"
    seed: Seed = 0
    budget_s: Annotated[float, Field(gt=0, le=36_000)] = 2400.0
    accounting: Literal["serial", "overlapped"] = "serial"
    stop_when: StopWhenConfig = StopWhenConfig()
    area: AreaConfig | None = None
    world: WorldConfig | None = None
    field: FieldConfig = FieldConfig()
    vehicle: VehicleConfig = VehicleConfig()
    camera: CameraConfig = CameraConfig()
    gp: GPConfig = GPConfig()
    representation: RepresentationConfig = RepresentationConfig()
    planner: PlannerConfig = PlannerConfig()
    metrics: MetricsConfig = MetricsConfig()
    autopilot: AutopilotConfig = AutopilotConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    export: ExportConfig = ExportConfig()
    output_dir: Path = Path("runs")

    @field_validator("name")
    @classmethod
    def _file_name(cls, v: str) -> str:
        if not re.fullmatch(NAME_PATTERN, v):
            raise ValueError(
                "must be a file name: 1 to 64 letters, digits, '.', '_' or '-', starting with a letter or digit"
            )
        return v

    @model_validator(mode="after")
    def _area_or_field(self) -> MissionConfig:
        if self.area is not None and "field" in self.model_fields_set:
            raise ValueError(
                "give the ground to map as 'area:' (a boundary) with the simulator's truth under it as 'world:' "
                "(image or synthetic, the same keys as 'field:'), or 'field:' alone (its label image or "
                "rectangle is both), not 'area:' and 'field:'"
            )
        if self.world is not None and self.area is None:
            raise ValueError("'world:' is placed under an 'area:': give the area too (or write the world as 'field:')")
        return self

    @property
    def has_world(self) -> bool:
        """Whether a ground truth lies under the area (a ``field:``, or an ``area:`` with a ``world:``)."""
        return self.area is None or self.world is not None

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
        top_m = max(self.vehicle.levels_m)
        climb_s = 2.0 * top_m / self.vehicle.climb_m_s
        if self.budget_s < climb_s:
            raise ValueError(
                f"budget_s {self.budget_s} s is shorter than the climb to {top_m} m and the descent from it "
                f"({climb_s:.1f} s at vehicle.climb_m_s {self.vehicle.climb_m_s} m/s): nothing could be flown"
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
        data = self.model_dump(mode="json", exclude={"field"} if self.area is not None else None)
        return yaml.safe_dump(data, sort_keys=False)

    def identity_hash(self) -> str:
        """What makes two flights one mission: the hash of the resolved mission less what may
        change from one battery to the next (the budget, the run directory, the connection).
        Keys younger than the journal's schema are left out while at their defaults, so a run
        journaled before them flies on."""
        data = self.model_dump(mode="json", exclude=set(FLIGHT_KEYS))
        for section, key in FLIGHT_SECTION_KEYS:
            del data[section][key]
        defaults = type(self)().model_dump(mode="json")
        for section, key in LATER_KEYS:
            if data[section][key] == defaults[section][key]:
                del data[section][key]
        for key in LATER_TOP_KEYS:
            if data[key] is None:
                del data[key]
        hyper = data["gp"]["hyper"]
        if hyper["method"] != "nuts":  # the sampler's settings play no part in a MAP mission
            hyper["nuts"] = dict(FIRST_NUTS_DEFAULTS)
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


FLIGHT_KEYS = ("budget_s", "output_dir", "autopilot", "export")
FLIGHT_SECTION_KEYS = (("gp", "max_memory_mb"),)  # the companion computer's memory, not the mission's
# the sampler's settings as the first journals hashed them: a mission that does not sample hashes
# these whatever gp.hyper.nuts says, so its run directories continue across changes of the sampler
FIRST_NUTS_DEFAULTS = {
    "num_warmup": 200,
    "num_samples": 100,
    "warm_warmup": 10,
    "summary": "mean",
    "max_tree_depth": 8,
    "max_points": None,
}
LATER_TOP_KEYS = ("area", "world")
LATER_KEYS = tuple(
    ("camera", key)
    for key in (
        "segmentation",
        "exg",
        "onnx",
        "kind",
        "device",
        "folder",
        "capture_timeout_s",
        "max_tilt_deg",
        "intrinsics",
        "mavlink",
        "max_failed_frames",
    )
) + (
    ("failsafe", "upload_fence"),
    ("gp", "sparse_refit_growth"),
    ("gp", "sparse_by_cost"),
    ("gp", "sparse_spacing_per_lengthscale"),
)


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
    message = error["msg"].removeprefix("Value error, ")
    if isinstance(value, dict) and kind == "value_error":  # a check across a section's keys: its message names them
        return message if not loc else f"{loc}: {message}"
    shown = repr(value) if not isinstance(value, dict) else "a mapping"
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


def _admits_bool(annotation: Any) -> bool:
    if annotation is bool or annotation is Any:
        return True
    return any(_admits_bool(a) for a in getattr(annotation, "__args__", ()))


def _section_of(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for a in getattr(annotation, "__args__", ()):
        found = _section_of(a)
        if found is not None:
            return found
    return None


def boolean_problems(model: type[BaseModel], data: Any, prefix: str = "") -> list[str]:
    """Keys of ``data`` given a boolean where ``model`` expects a number (YAML's ``true`` would
    pass as 1): one message each. Free-form sections are left to their own checks."""
    if not isinstance(data, dict):
        return []
    found: list[str] = []
    for key, value in data.items():
        info = model.model_fields.get(key) if isinstance(key, str) else None
        if info is None:
            continue
        where = f"{prefix}{key}"
        section = _section_of(info.annotation)
        if section is not None and isinstance(value, dict):
            found += boolean_problems(section, value, f"{where}.")
        elif not _admits_bool(info.annotation):
            items = value if isinstance(value, list) else [value]
            flat = [v for item in items for v in (item if isinstance(item, list) else [item])]
            if any(isinstance(v, bool) for v in flat):
                found.append(f"{where}: {value!r} is not allowed: expected a number, not a boolean")
    return found


def parse_mission(data: Any, *, source: str = "mission", base_dir: Path | None = None) -> MissionConfig:
    """Validate a mission given as parsed YAML. Raises ``ConfigError`` naming each bad key."""
    booleans = boolean_problems(MissionConfig, data)
    if booleans:
        raise ConfigError(booleans, source=source)
    mission = validate_mapping(
        MissionConfig, {} if data is None else data, source=source, what="the file", describe=_describe
    )
    base = base_dir if base_dir is not None else Path.cwd()
    updates: dict[str, Any] = {}
    if mission.field.image is not None:
        image = mission.field.image if mission.field.image.is_absolute() else base / mission.field.image
        updates["field"] = mission.field.model_copy(update={"image": image.resolve()})
    if mission.world is not None and mission.world.image is not None:
        updates["world"] = mission.world.model_copy(update={"image": _under(base, mission.world.image)})
    if mission.area is not None:
        area = mission.area
        exclusions = [
            e if e.file is None else e.model_copy(update={"file": _under(base, e.file)}) for e in area.exclusions
        ]
        file = None if area.file is None else _under(base, area.file)
        updates["area"] = area.model_copy(update={"file": file, "exclusions": exclusions})
    if not mission.output_dir.is_absolute():
        updates["output_dir"] = (Path.cwd() / mission.output_dir).resolve()
    camera: dict[str, Any] = {}
    onnx = mission.camera.onnx
    if onnx is not None and not onnx.model.is_absolute():
        camera["onnx"] = onnx.model_copy(update={"model": (base / onnx.model).resolve()})
    if mission.camera.folder is not None and not mission.camera.folder.is_absolute():
        camera["folder"] = (base / mission.camera.folder).resolve()
    if camera:
        updates["camera"] = mission.camera.model_copy(update=camera)
    key = mission.autopilot.signing_key_file
    if key is not None and not key.is_absolute():
        updates["autopilot"] = mission.autopilot.model_copy(update={"signing_key_file": (base / key).resolve()})
    return mission.model_copy(update=updates)


def _under(base: Path, path: Path) -> Path:
    return (path if path.is_absolute() else base / path).resolve()


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class _MissionLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a key given twice in one mapping (YAML would keep the last)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        first: dict[tuple[str, str], int] = {}
        for key, _ in node.value:
            if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                line = key.start_mark.line + 1
                seen = first.setdefault((key.tag, key.value), line)
                if seen != line:
                    raise _DuplicateKey(
                        f"key '{key.value}' is given twice in one mapping, at lines {seen} and {line}: keep one"
                    )
        return super().construct_mapping(node, deep=deep)


def _expanded_nodes(node: yaml.Node, memo: dict[int, int]) -> int:
    """How many nodes ``node`` stands for with every alias expanded (an alias is the node it names)."""
    known = memo.get(id(node))
    if known is not None:
        return known
    memo[id(node)] = MAX_YAML_NODES + 1  # a node that holds itself never finishes expanding
    if isinstance(node, yaml.MappingNode):
        n = 1 + sum(_expanded_nodes(k, memo) + _expanded_nodes(v, memo) for k, v in node.value)
    elif isinstance(node, yaml.SequenceNode):
        n = 1 + sum(_expanded_nodes(v, memo) for v in node.value)
    else:
        n = 1
    memo[id(node)] = n = min(n, MAX_YAML_NODES + 1)
    return n


def parse_yaml(text: str) -> Any:
    """``text`` parsed as YAML, with duplicate keys refused and aliases bounded: a document that
    expands to more than ``MAX_YAML_NODES`` nodes (nested anchors, "billion laughs") is a
    ``yaml.YAMLError`` before it is built."""
    loader = _MissionLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_nodes(node, {}) > MAX_YAML_NODES:
            raise _DuplicateKey(
                f"the document expands to more than {MAX_YAML_NODES} nodes (nested anchors and aliases); "
                "write the values out"
            )
        return loader.construct_document(node)
    finally:
        loader.dispose()


def read_yaml(path: Path) -> Any:
    """The parsed YAML of a file; ``ConfigError`` for a missing file, bad YAML (a key given twice,
    aliases that expand past ``MAX_YAML_NODES``) or binary data."""
    if not path.is_file():
        raise ConfigError([f"no such file: {path}"], source=str(path))
    size = path.stat().st_size
    if size > MAX_MISSION_FILE_BYTES:
        raise ConfigError(
            [f"the file holds {size} bytes, more than the {MAX_MISSION_FILE_BYTES} a mission may"], source=str(path)
        )
    try:
        return parse_yaml(path.read_text(encoding="utf-8"))
    except _DuplicateKey as exc:
        raise ConfigError([f"not valid YAML: {exc.message}"], source=str(path)) from None
    except RecursionError:
        raise ConfigError(["not valid YAML: nested too deep"], source=str(path)) from None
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
