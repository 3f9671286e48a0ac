# The weed-seeking IPP against the lawnmower and the oracle on paper-size synthetic fields of
# every regime (60 x 40 m, 0.24 ha), 20 generator seeds each (the start is the field's centre),
# 900 s of battery: the "never more than 1.05x the lawnmower's t80" check.
name: weed_regimes
base:
  budget_s: 900
  field:
    synthetic: {size_m: [60, 40]}
axes:
  planner.kind: [ipp, lawnmower, oracle]
  field.synthetic.regime: [patchy, dispersed, one_dominant, sparse, uniform]
  field.synthetic.seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]
run_timeout_s: 3600
