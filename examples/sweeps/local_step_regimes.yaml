# The weed objective's local step compared on paper-size synthetic fields of every regime
# (60 x 40 m, 20 generator seeds each, start at the centre, 900 s): the least-latency route
# alone (hop_margin null), the route with hops to richer tiles at 1.0 and 1.25 times its rate,
# and the graph's receding-horizon paths with hops to every tile. The lawnmower's t80 to pair
# with comes from weed_regimes.yaml (the same fields).
name: local_step_regimes
base:
  budget_s: 900
  field:
    synthetic: {size_m: [60, 40]}
zip:
  - planner.weed.local: [route, route, route, paths]
    planner.weed.hop_margin: [null, 1.0, 1.25, null]
axes:
  field.synthetic.regime: [patchy, sparse, one_dominant, dispersed, uniform]
  field.synthetic.seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]
run_timeout_s: 3600
