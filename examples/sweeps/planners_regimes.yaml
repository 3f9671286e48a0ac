# The planners on paper-size synthetic fields (60 x 40 m, 0.24 ha) of every weed regime, 10
# generator seeds each (the start is the field's centre), 900 s of battery.
name: planners_regimes
base:
  budget_s: 900
  field:
    synthetic: {size_m: [60, 40]}
axes:
  planner.kind: [ipp, lawnmower, oracle, random]
  planner.objective: [paper, weed]
  field.synthetic.regime: [patchy, dispersed, one_dominant, sparse, uniform]
  field.synthetic.seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
run_timeout_s: 3600
