# The planners on WeedMap field 000: the receding-horizon IPP (the paper's objective and the
# weed-seeking one) against the lawnmower survey, the ground-truth oracle and random waypoints,
# from 10 random start points, 900 s of battery.
# Its runs are also runs of planners.yaml (the same missions hash to the same run), so flying
# this one first into the same --out leaves planners.yaml less to do.
name: planners_000
base: ../missions/weedmap000.yaml
axes:
  planner.kind: [ipp, lawnmower, oracle, random]
  planner.objective: [paper, weed]
  budget_s: [900]
starts: {random: 10, seed: 0}
run_timeout_s: 3600
