# The weed objective's local step compared on WeedMap field 000 (10 random start points, 2400 s):
# the route alone, the route with hops at 1.0 and 1.25 times its rate, and the graph's paths.
# The lawnmower's t80 to pair with comes from planners_000_2400s.yaml (the same starts).
name: local_step_000
base: ../missions/weedmap000.yaml
zip:
  - planner.weed.local: [route, route, route, paths]
    planner.weed.hop_margin: [null, 1.0, 1.25, null]
axes:
  budget_s: [2400]
starts: {random: 10, seed: 0}
run_timeout_s: 3600
