# The planners on 4 ha (200 x 200 m) synthetic fields, patchy and with one dominant patch, 10
# generator seeds each, 1200 s of battery: fields one battery cannot cover, so what counts is
# how much weed is found in time.
name: planners_large
base:
  budget_s: 1200
  field:
    synthetic: {size_m: [200, 200]}
axes:
  planner.kind: [ipp, lawnmower, oracle, random]
  planner.objective: [paper, weed]
  field.synthetic.regime: [patchy, one_dominant]
  field.synthetic.seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
run_timeout_s: 3600
