# The planners on a 4 ha (200 x 200 m) patchy synthetic field, 10 generator seeds, 1200 s of
# battery: a field the battery cannot cover, so what counts is how much weed is found in time.
name: planners_large
base:
  budget_s: 1200
  field:
    synthetic: {size_m: [200, 200], regime: patchy}
axes:
  planner.kind: [ipp, lawnmower, oracle, random]
  field.synthetic.seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
run_timeout_s: 3600
