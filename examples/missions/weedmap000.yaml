# WeedMap RedEdge field 000 (Sa et al., Remote Sensing 2018), ground-truth labels at 1.04 cm/px.
# The path is relative to this file: the project's checkout sits beside the shared data folder.
# The planner is the default one (the weed-seeking objective); paper.yaml flies the paper's.
name: weedmap000
seed: 0
budget_s: 2400.0
field:
  image: ../../../shared/data/weedmap/000_gt.png
  gsd_m: 0.0104
planner:
  kind: ipp
