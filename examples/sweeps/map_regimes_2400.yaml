# The map as the product on paper-size synthetic fields (60 x 40 m) of every regime, the paper's
# 2400 s battery (map_regimes.yaml flies 900 s): the weed-seeking IPP against the lawnmower on the
# common yardstick and the treatment zones each map draws, at export.treat_above alone and with
# export.treat_share 0.97; 10 generator seeds.
name: map_regimes_2400
base:
  budget_s: 2400
  field:
    synthetic: {size_m: [60, 40]}
axes:
  planner.kind: [ipp, lawnmower]
  field.synthetic.regime: [patchy, dispersed, one_dominant, sparse, uniform]
  field.synthetic.seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
  export.treat_share: [null, 0.97]
run_timeout_s: 3600
