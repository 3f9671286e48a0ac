# The paper's mission on WeedMap field 000 (2400 s, serial accounting) with the paper's refit
# schedule (every 10 frames) and the adaptive one, from 10 random start points: what the
# adaptive schedule saves in charged compute, and what it costs in map accuracy and weed found.
name: refit_schedule_000
base: ../missions/paper.yaml
axes:
  gp.refit_schedule: [every, adaptive]
  budget_s: [2400]
starts: {random: 10, seed: 0}
run_timeout_s: 3600
