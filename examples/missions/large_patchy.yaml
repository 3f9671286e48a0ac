# A 4 ha patchy synthetic field (200 x 200 m) that one battery of 1200 s cannot cover: what
# counts is how much weed is found in time. The planner is the default one.
name: large_patchy
budget_s: 1200.0
field:
  synthetic:
    seed: 1
    size_m: [200.0, 200.0]
    regime: patchy
