# The default mission, written out: what `weedmap-agent run` flies with no file.
# Every value is the paper's default unless noted; the planner's objective is the weed-seeking
# one, which finds weed sooner than the paper's in the sweeps (README); examples/missions/paper.yaml
# is the paper's own.
name: default
seed: 0
budget_s: 2400.0            # one battery, 40 min
accounting: serial          # serial: compute is charged to the budget (the paper); overlapped: plan while flying
stop_when:
  mean_variance_below: null # end once the mean posterior variance is this low (null: never)
field:
  synthetic:                # the built-in generator: crop rows plus clustered weed patches
    seed: 0
    size_m: [60.0, 40.0]
    n_patches: 12
    patch_radius_m: 3.0
    weed_density: 0.3
    row_spacing_m: 0.5
    row_heading_deg: 0.0
vehicle:
  alt_m: 7.0                # take-off altitude
  altitudes_m: null         # null: [alt_m]; e.g. [7, 14, 21]: the planner picks each waypoint's altitude
  speed_m_s: 2.0
  climb_m_s: 1.0            # climbs and descents between altitudes
  start_m: null             # null: the centre of the field
camera:
  fov_deg: 33.0             # both axes: a square footprint of 4.15 m at 7 m
  resolution_px: null       # null: one pixel per ground sample at the lowest altitude
  cells_per_side: null      # k: k x k sub-cell samples a frame; null: 2 with the weed objective, 1 with
                            # the paper's (one sample per frame)
                            # (a frame from n times the lowest altitude gives n·k a side)
  noise_model:              # a frame from altitude h has noise variance σn²·r(h), r(ref_alt_m) = 1
    kind: linear            # linear: r = 1 + slope·(h/ref − 1); saturating: (1 − e^(−b·h)) / (1 − e^(−b·ref))
    ref_alt_m: 7.0
    slope: 1.0
    rate_per_m: 0.05        # b of the saturating form
  kind: simulated           # simulated | opencv (device) | folder (folder) | mavlink (mavlink.connect)
  device: null              # opencv: 0, /dev/video0, rtsp://..., or a GStreamer pipeline ending in appsink
  folder: null              # folder: where another process writes the camera's images
  mavlink: null             # {connect, target_system: 1, target_component: 100, image_root: null}
  capture_timeout_s: 5.0    # a real camera silent this long: the frame is skipped and journaled
  max_tilt_deg: 15.0        # frames taken tilted beyond this are skipped
  intrinsics: null          # {fx_px, fy_px, cx_px, cy_px, width_px, height_px}; null: fov_deg across the width
  segmentation: labels      # labels (the simulator's colours) | exg (real RGB, off the crop rows) | onnx
  exg:
    row_spacing_m: 0.5      # the crop's row spacing
    min_row_cover: 0.25     # a row band less green than this: no rows in the frame, all green is weed
  onnx: null                # {model: FILE.onnx, input_name, output_name, weed_class: 1, threshold: 0.5, mean_rgb, std_rgb}
gp:
  refit_every: 10           # frames between hyperparameter refits (at least, with the adaptive schedule)
  refit_schedule: every     # every: the paper's; adaptive: when the frames grew refit_growth x or the data surprise the fit
  refit_growth: 1.5
  refit_surprise: 2.5       # the new samples' mean squared standardised residual over 2.5: a refit
  refit_tol: 0.05           # adaptive: new hyperparameters within 5 % of the old keep the factor
  jitter: 1.0e-06
  grid_cells: 128           # posterior grid: 128 x 128 cells over the field's larger side
  hyper:
    method: map
    max_iter: 100
representation:
  kind: quadtree
  quadtree:
    max_depth: 6
    mean_tol: 0.02          # split while the posterior mean varies more than this inside a cell
    var_tol: 0.1            # ... or the variance varies more than this fraction of its maximum
  fallback_samples: 10      # a sparse grid of candidates until this many frames are in
  fallback_cells_per_side: 8
planner:
  kind: ipp
  objective: weed           # expected weed newly seen per second (not the paper's; see paper.yaml)
  weed:
    kappa: 0.1              # weight of the posterior std
    floor: 0.01             # value of a m2 of unseen ground
    frame_s: 0.5            # what a frame costs beyond its flight, s
    survey_weight: 1.0      # frames above detection altitude gain survey_weight·(κσ + floor) per unseen m2
    local: route            # the least-latency route over the open tiles; paths: the graph's 4-step paths
    hop_margin: 1.25        # a hop to a richer tile beats the route when it gains 1.25x its rate (null: never)
  horizon: 4
  lambda_cost: 0.15         # per metre of path (objective paper)
  lambda_visit: 400.0       # times the fraction of the path's waypoints already seen (objective paper)
  max_paths: 20000
metrics:
  rmse_points: 5000
  detect_alt_m: null        # weed is found only by frames at or below this altitude (null: the lowest)
export:                     # the GIS products (weedmap-agent export RUN_DIR)
  treat_above: 0.05         # treatment zones: mapped weed fraction above this
  buffer_m: 0.5             # ... grown by this much, kept inside the field
  min_zone_area_m2: 1.0     # ... and no smaller than this
  pixel_m: null             # the GeoTIFFs' pixel; null: the map's grid cell
output_dir: runs
