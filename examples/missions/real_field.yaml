# A real flight: a 60 x 40 m field whose south-west corner is `autopilot.origin`, an RGB camera on
# the companion computer (GStreamer from a CSI/USB camera), Excess Green segmentation off the crop
# rows, an ArduCopter on the companion computer's serial port. Validate it, fly it against SITL,
# then fly it (README: "Taking it to a real field").
name: real-field
seed: 0
budget_s: 900.0                   # one battery, less what take-off and landing take
field:
  synthetic:
    size_m: [60.0, 40.0]          # the field's rectangle in field metres: x along heading_deg + 90°, y along heading_deg
    row_spacing_m: 0.5
vehicle:
  alt_m: 7.0                      # above the take-off point: keep to flat fields
  speed_m_s: 2.0
  start_m: [5.0, 5.0]             # where the vehicle takes off, in field metres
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
  placement: origin
  origin: {lat_deg: 47.4502, lon_deg: 8.6824, alt_m: 550.0}   # field (0, 0) on Earth
  heading_deg: 0.0                # compass bearing of the field's +y axis
  end_action: rtl
failsafe:
  battery_reserve_pct: 25.0
  geofence_margin_m: 3.0
  min_alt_m: 5.0
  max_alt_m: 15.0
export:
  treat_above: 0.05
  buffer_m: 0.5
  min_zone_area_m2: 2.0
