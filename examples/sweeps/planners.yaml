# The whole planner study: the IPP (the paper's objective and the weed-seeking one) against the lawnmower, the oracle and random waypoints on
# WeedMap field 000, on paper-size synthetic fields of every regime (60 x 40 m, 0.24 ha), and on
# 4 ha fields (200 x 200 m) where one battery cannot cover the field. Each field is flown from
# 10 random start points; paper-size fields get 900 s of battery, the large ones 1200 s.
#   weedmap-agent sweep examples/sweeps/planners.yaml --plan     # the runs, without flying
#   weedmap-agent sweep examples/sweeps/planners.yaml            # a local Ray, every core
#   weedmap-agent report sweeps/planners
name: planners
base: ../missions/weedmap000.yaml
axes:
  planner.kind: [ipp, lawnmower, oracle, random]
  planner.objective: [paper, weed]
zip:
  - field:
      - {image: ../../../shared/data/weedmap/000_gt.png, gsd_m: 0.0104}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: patchy}}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: dispersed}}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: one_dominant}}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: sparse}}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: uniform}}
      - {synthetic: {seed: 1, size_m: [200, 200], regime: patchy}}
      - {synthetic: {seed: 1, size_m: [200, 200], regime: one_dominant}}
    budget_s: [900, 900, 900, 900, 900, 900, 1200, 1200]
starts: {random: 10, seed: 0}
run_timeout_s: 3600
