# Survey-then-inspect on 4 ha fields (200 x 200 m) that one battery of 1200 s cannot cover: the
# weed-seeking IPP at 7 m only and with 21 m survey frames, against the lawnmower, 10 generator
# seeds of each regime (start at the field's centre).
#   weedmap-agent sweep examples/sweeps/altitudes_large.yaml --max-parallel 2
name: altitudes_large
base:
  budget_s: 1200
  field:
    synthetic: {size_m: [200, 200]}
zip:
  - planner.kind: [ipp, ipp, lawnmower]
    vehicle.altitudes_m: [null, [7, 21], null]
axes:
  field.synthetic.regime: [patchy, one_dominant, dispersed, uniform]
  field.synthetic.seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
run_timeout_s: 3600
