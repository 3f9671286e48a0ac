# planners_000_2400s.yaml over WeedMap 000 given as a grower's boundary with the label image
# under it: the field frame north-up as the image's (area.heading_deg 0) and along the boundary's
# dominant edge (null), the world placed under each; make_weedmap000.py wrote it.
name: planners_000_area_2400s
base: ../missions/weedmap000_area.yaml
axes:
  planner.kind: [ipp, lawnmower, oracle, random]
  planner.objective: [paper, weed]
zip:
  - area.heading_deg: [0.0, null]
    world.centre_m: [[30.7373, 30.4407], [36.1282, 15.8116]]
    world.rotation_deg: [-0.0003, -46.4985]
starts: {random: 10, seed: 0}
run_timeout_s: 3600
