# A grower's field from a boundary file (kml): 0.47 ha, irregular, with a pond inside it and a
# pylon by its east edge, each a no-fly zone grown by 2 m. The field frame is derived from the
# boundary (x along its dominant edge, the bounding box from (0, 0)); the simulator's ground truth
# is a synthetic world filling the boundary. The same field is given as farm_geojson.yaml,
# farm_kml.yaml and farm_plan.yaml: the three resolve to the same area.
name: farm-kml
budget_s: 1500.0
area:
  file: ../fields/farm.kml
  feature: field                  # the file holds the field and its pond
  exclusion_margin_m: 2.0         # each no-fly zone grown by this much
  exclusions:
    - file: ../fields/farm.kml
      feature: pond
    - circle: {lat_deg: 47.4515238, lon_deg: 8.6849487, radius_m: 4.0}   # the pylon
  takeoff_latlon_deg: [47.4512600, 8.6842000]
world:
  synthetic: {seed: 3, regime: patchy}
failsafe:
  geofence_margin_m: 3.0
