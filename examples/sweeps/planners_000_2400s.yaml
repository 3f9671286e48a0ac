# The planners on WeedMap field 000 with the paper's full battery (2400 s), from 10 random start
# points: how soon each finds the weed, and whether the mission ends itself once the map is done.
name: planners_000_2400s
base: ../missions/weedmap000.yaml
axes:
  planner.kind: [ipp, lawnmower, oracle, random]
  planner.objective: [paper, weed]
starts: {random: 10, seed: 0}
run_timeout_s: 3600
