# A 4 ha patchy synthetic field (200 x 200 m) that one battery of 1200 s cannot cover: what
# counts is how much weed is found in time. The planner is the default one.
name: large_patchy
budget_s: 1200.0
field:
  synthetic:
    seed: 1
    size_m: [200.0, 200.0]
    regime: patchy
gp:
  # past a few hundred observations the exact map's refits every 10 frames cost more than a
  # sparse map refitted as its frames grow: go sparse then, on a lattice dense enough (0.4 ℓ)
  # to keep the exact map's RMSE (docs/performance.md, "A farm, battery after battery")
  sparse_by_cost: true
  sparse_spacing_per_lengthscale: 0.4
