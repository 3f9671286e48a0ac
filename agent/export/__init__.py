"""GIS products of a run: COG rasters of the map, the sprayer's treatment zones, the flight."""
