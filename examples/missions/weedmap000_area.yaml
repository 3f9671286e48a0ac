# WeedMap field 000 as a grower would give it: its boundary from a GeoJSON
# (../fields/weedmap000.geojson, the field mask's outline), the label image placed under it as the
# simulator's world. The field frame is the boundary's own (x along its dominant edge), so the
# image lies turned in it; make_weedmap000.py wrote both files. The same field as weedmap000.yaml.
name: weedmap000-area
seed: 0
budget_s: 2400.0
area:
  file: ../fields/weedmap000.geojson
world:
  image: ../../../shared/data/weedmap/000_gt.png
  gsd_m: 0.0104
  centre_m: [36.1282, 15.8116]
  rotation_deg: -46.4985
planner:
  kind: ipp
