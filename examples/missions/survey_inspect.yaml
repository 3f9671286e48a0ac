# Survey-then-inspect on WeedMap field 000: the weed-seeking planner may take each frame from 7 m
# or from 14 m. A 14 m frame covers four times the ground at half the ground sample distance, its
# samples enter the GP with twice the noise variance (the linear noise model), and it finds no
# weed: only 7 m frames count towards weed coverage (metrics.detect_alt_m). [7, 14] is the best
# of the altitude sets in the altitudes sweep (examples/sweeps/altitudes.yaml); on every field
# measured there, 7 m alone (weedmap000.yaml) still finds the weed sooner (README, "Survey then
# inspect").
name: survey_inspect
budget_s: 2400.0
field:
  image: ../../../shared/data/weedmap/000_gt.png
  gsd_m: 0.0104
vehicle:
  alt_m: 7.0
  altitudes_m: [7.0, 14.0]
  climb_m_s: 1.0
camera:
  noise_model: {kind: linear, ref_alt_m: 7.0, slope: 1.0}
metrics:
  detect_alt_m: 7.0
planner:
  kind: ipp
  objective: weed
