# The lawnmower baseline on WeedMap field 000: boustrophedon lanes along the field's long axis,
# frames at footprint spacing, same altitude, speed and budget as the IPP mission.
name: weedmap000-lawnmower
seed: 0
budget_s: 2400.0
field:
  image: ../../../shared/data/weedmap/000_gt.png
  gsd_m: 0.0104
planner:
  kind: lawnmower
  lawnmower:
    overlap: 0.0
