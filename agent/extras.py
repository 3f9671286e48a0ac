"""The optional parts of an install: what each extra brings, and a clear refusal where one is missing.

``pip install weedmap-agent`` flies a mission (the in-process simulator or pymavlink), maps it and writes
its plots. What an onboard computer does not need comes with an extra:

- ``gis``: rasterio and pyogrio, for a boundary file as the mission's area and the run's GIS products
  (COG GeoTIFFs, treatment-zone Shapefile/GeoJSON);
- ``lab``: Ray, scikit-image and imagehash, for sweeps, their report and the simulator's fidelity check;
- ``onnx``: onnxruntime, for an ONNX segmentation model;
- ``mavsdk``: the MAVSDK library, for ``autopilot.backend: mavsdk``.
"""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

EXTRAS: dict[str, tuple[str, ...]] = {
    "gis": ("rasterio", "pyogrio", "affine"),
    "lab": ("ray", "skimage", "imagehash"),
    "onnx": ("onnxruntime",),
    "mavsdk": ("mavsdk",),
}


class MissingExtraError(RuntimeError):
    """A feature asked for needs a library that this install does not have."""

    def __init__(self, module: str, extra: str, needed_for: str) -> None:
        self.module = module
        self.extra = extra
        super().__init__(
            f"{needed_for} needs {module}, which is not installed: pip install 'weedmap-agent[{extra}]' "
            f"(or, in a checkout, pip install '.[{extra}]')"
        )


def _extra_of(module: str) -> str:
    top = module.split(".")[0]
    for extra, modules in EXTRAS.items():
        if top in modules:
            return extra
    raise ValueError(f"{module} belongs to no extra; expected one of {sorted(m for ms in EXTRAS.values() for m in ms)}")


def available(module: str) -> bool:
    """Whether ``module`` (an extra's library) can be imported, without importing it."""
    _extra_of(module)
    try:
        return importlib.util.find_spec(module.split(".")[0]) is not None
    except (ImportError, ValueError):
        return False


def require(module: str, needed_for: str) -> ModuleType:
    """Import ``module`` from its extra, or raise :class:`MissingExtraError` naming the extra to install."""
    extra = _extra_of(module)
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and exc.name.split(".")[0] != module.split(".")[0]:
            raise  # the library is there, one of its own dependencies is not: that is its error, not ours
        raise MissingExtraError(module, extra, needed_for) from exc


def missing(extra: str) -> list[str]:
    """The libraries of ``extra`` that this install lacks."""
    if extra not in EXTRAS:
        raise ValueError(f"unknown extra {extra!r}; expected one of {sorted(EXTRAS)}")
    return [m for m in EXTRAS[extra] if not available(m)]
