# A short mission on a small synthetic field: two minutes of battery, a few seconds to fly.
name: small-synthetic
seed: 1
budget_s: 120.0
field:
  synthetic:
    seed: 1
    size_m: [30.0, 30.0]
    n_patches: 5
    patch_radius_m: 2.5
gp:
  grid_cells: 64
