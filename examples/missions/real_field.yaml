# A real flight: the grower's field from its boundary file (../fields/farm.geojson: the field and
# its pond), the pylon by its east edge as a round no-fly zone, an RGB camera on the companion
# computer (GStreamer from a CSI/USB camera), Excess Green segmentation off the crop rows, an
# ArduCopter on the companion computer's serial port. No world lies under the area: the summary
# carries only the figures that need no ground truth. Validate it, fly it against SITL with its
# home at the take-off point, then fly it (README: "Taking it to a real field").
name: real-field
seed: 0
budget_s: 900.0                   # one battery, less what take-off and landing take
area:
  file: ../fields/farm.geojson
  feature: field
  exclusions:
    - file: ../fields/farm.geojson
      feature: pond
    - circle: {lat_deg: 47.4515238, lon_deg: 8.6849487, radius_m: 4.0}   # the pylon
  exclusion_margin_m: 2.0         # each no-fly zone grown by this much
  takeoff_latlon_deg: [47.4512600, 8.6842000]
vehicle:
  alt_m: 7.0                      # above the take-off point: keep to flat fields
  speed_m_s: 2.0
camera:
  kind: opencv
  device: "v4l2src device=/dev/video0 ! video/x-raw,width=1280,height=720 ! videoconvert ! video/x-raw,format=BGR ! appsink drop=true max-buffers=1"
  fov_deg: 33.0                   # across the image's width (the planner's footprint side at alt_m)
  capture_timeout_s: 3.0
  max_tilt_deg: 10.0
  segmentation: exg
  exg:
    row_spacing_m: 0.5            # the crop's row spacing
autopilot:
  connect: serial:/dev/ttyAMA0:921600
  end_action: rtl
failsafe:
  battery_reserve_pct: 25.0
  geofence_margin_m: 3.0
  min_alt_m: 5.0
  max_alt_m: 15.0
  upload_fence: true              # the boundary and the no-fly zones as the autopilot's own fence too
export:
  treat_above: 0.05
  buffer_m: 0.5
  min_zone_area_m2: 2.0
