# The weed objective (7 m) against the lawnmower on 4 ha (200 x 200 m) synthetic fields of four
# regimes, 10 generator seeds each (start at the field's centre), 1200 s of battery: one battery
# covers about a fifth of the field, so what counts is how much of the weed is found in time.
name: weed_large
base:
  budget_s: 1200
  field:
    synthetic: {size_m: [200, 200]}
axes:
  field.synthetic.regime: [one_dominant, patchy, dispersed, uniform]
  planner.kind: [ipp, lawnmower]
  field.synthetic.seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
run_timeout_s: 3600
