# The paper's own experiment: WeedMap field 000 flown with the paper's planner (objective
# paper: U = MI - 0.15 length - 400 revisit over 4-step paths on the quadtree's graph), 2400 s.
name: paper
seed: 0
budget_s: 2400.0
field:
  image: ../../../shared/data/weedmap/000_gt.png
  gsd_m: 0.0104
representation:
  kind: quadtree
planner:
  kind: ipp
  objective: paper
