"""The representations by name, as the mission YAML spells them.

Each entry is a module ``agent/mapping/representations/<name>.py`` exposing
``build_<name>(grid, mean_map, var_map, settings)`` and a frozen ``<Name>Settings`` dataclass;
modules are imported on first use, so importing the registry is cheap and one representation's
dependencies (JAX for jump flooding, …) load only when it is built. Adding a representation is
one new module and one line in ``_ENTRIES``.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from typing import Any

import numpy as np

from agent.mapping.grid import Grid
from agent.mapping.representations.base import Partition, RepresentationBuilder, RepresentationError

# name -> (module, builder, settings class)
_ENTRIES: dict[str, tuple[str, str, str]] = {
    "quadtree": ("quadtree", "build_quadtree", "QuadtreeSettings"),
    "voronoi": ("voronoi", "build_voronoi", "VoronoiSettings"),
    "wedgelet": ("wedgelet", "build_wedgelet", "WedgeletSettings"),
    "bsp_lse": ("bsp_lse", "build_bsp_lse", "BspLseSettings"),
    "bsp_region": ("bsp_region", "build_bsp_region", "BspRegionSettings"),
    "hexagon": ("hexagon", "build_hexagon", "HexagonSettings"),
}
NAMES: tuple[str, ...] = tuple(_ENTRIES)


def _module(name: str) -> Any:
    if name not in _ENTRIES:
        raise RepresentationError(f"unknown representation {name!r}; expected one of {', '.join(NAMES)}")
    return importlib.import_module(f"agent.mapping.representations.{_ENTRIES[name][0]}")


def builder(name: str) -> RepresentationBuilder:
    """The ``build_<name>`` function of representation ``name``."""
    return getattr(_module(name), _ENTRIES[name][1])


def settings_class(name: str) -> type:
    """The frozen settings dataclass of representation ``name``."""
    return getattr(_module(name), _ENTRIES[name][2])


def make_settings(name: str, overrides: Mapping[str, Any] | None = None) -> Any:
    """Settings of ``name``: its defaults with ``overrides`` (e.g. from the mission YAML) applied.

    Unknown keys raise ``RepresentationError`` naming the key and the allowed ones; bad values
    raise the settings class's own ``RepresentationError``.
    """
    cls = settings_class(name)
    fields = [f.name for f in dataclasses.fields(cls)]
    extra = sorted(set(overrides or {}) - set(fields))
    if extra:
        raise RepresentationError(f"unknown {name} setting(s) {', '.join(extra)}; expected some of {', '.join(fields)}")
    try:
        return cls(**dict(overrides or {}))
    except TypeError as err:
        raise RepresentationError(f"bad {name} settings {dict(overrides or {})}: {err}") from err


def build_representation(
    name: str,
    grid: Grid,
    mean_map: np.ndarray,
    var_map: np.ndarray | None,
    settings: Any = None,
) -> Partition:
    """Build representation ``name`` over ``grid``.

    ``settings``: ``None`` (the defaults), an instance of the representation's settings class,
    or a mapping of overrides (see ``make_settings``).
    """
    build = builder(name)
    if settings is None:
        return build(grid, mean_map, var_map)
    if isinstance(settings, Mapping):
        settings = make_settings(name, settings)
    cls = settings_class(name)
    if not isinstance(settings, cls):
        raise RepresentationError(f"expected {cls.__name__} settings for {name!r}, got {type(settings).__name__}")
    return build(grid, mean_map, var_map, settings)


def _lazy(name: str) -> RepresentationBuilder:
    def build(grid: Grid, mean_map: np.ndarray, var_map: np.ndarray | None, settings: Any = None) -> Partition:
        return build_representation(name, grid, mean_map, var_map, settings)

    build.__name__ = f"build_{name}"
    build.__doc__ = f"Build the {name} representation (imports its module on first call)."
    return build


REPRESENTATIONS: dict[str, RepresentationBuilder] = {name: _lazy(name) for name in NAMES}
