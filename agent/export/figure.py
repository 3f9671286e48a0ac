"""``zones.png``: the treatment zones outlined over the weed-fraction raster they were drawn from
(the frames' seen share where they looked, the posterior mean elsewhere), in UTM metres."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agent.export.raster import UtmGrid  # noqa: E402
from agent.export.zones import Zone  # noqa: E402


def plot_zones(path: Path, zones_px: np.ndarray, ugrid: UtmGrid, zones: Sequence[Zone], *, treat_above: float) -> Path:
    west, south, east, north = ugrid.bounds_m
    shown = np.ma.masked_where(~ugrid.valid, zones_px)
    fig, ax = plt.subplots(figsize=(8, 7), constrained_layout=True)
    im = ax.imshow(shown, extent=(west, east, south, north), cmap="YlOrRd", vmin=0.0, vmax=max(0.2, 2 * treat_above))
    for z in zones:
        for ring in (z.polygon.exterior, *z.polygon.interiors):
            xy = np.asarray(ring.coords)
            ax.plot(xy[:, 0], xy[:, 1], "-", color="#1f4e9c", lw=1.4)
    fig.colorbar(im, ax=ax, label="weed fraction (seen share where frames looked, else posterior mean)")
    total = sum(z.area_m2 for z in zones)
    ax.set_title(f"{len(zones)} treatment zones (weed fraction > {treat_above:g}), {total:.0f} m²")
    epsg = ugrid.crs.to_epsg()
    ax.set_xlabel(f"easting (m, EPSG:{epsg})")
    ax.set_ylabel("northing (m)")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.tick_params(axis="x", labelrotation=30)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
