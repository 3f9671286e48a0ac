# Altitude that never hurts: the weed-seeking IPP at 7 m only and with 21 m survey frames to
# choose from (the survey weighed by the share of the unseen ground the battery cannot frame from
# 7 m), on WeedMap field 000 and paper-size synthetic fields of every regime (60 x 40 m),
# 10 random start points each, 900 s of battery.
#   weedmap-agent sweep examples/sweeps/altitudes_never_worse.yaml --max-parallel 2
name: altitudes_never_worse
base: ../missions/weedmap000.yaml
zip:
  - planner.kind: [ipp, ipp]
    vehicle.altitudes_m: [null, [7, 21]]
  - field:
      - {image: ../../../shared/data/weedmap/000_gt.png, gsd_m: 0.0104}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: patchy}}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: dispersed}}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: one_dominant}}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: sparse}}
      - {synthetic: {seed: 1, size_m: [60, 40], regime: uniform}}
axes:
  budget_s: [900]
starts: {random: 10, seed: 0}
run_timeout_s: 3600
