# The map as the product on WeedMap field 000: the weed-seeking IPP against the lawnmower on the
# common yardstick (the posterior grid's cells) and the treatment zones each map draws, at
# export.treat_above alone and with export.treat_share 0.97 (the zones hold 97 % of the weed the
# map holds); 10 random starts, 900 s and the paper's 2400 s.
name: map_000
base: ../missions/weedmap000.yaml
axes:
  planner.kind: [ipp, lawnmower]
  budget_s: [900, 2400]
  export.treat_share: [null, 0.97]
starts: {random: 10, seed: 0}
run_timeout_s: 3600
