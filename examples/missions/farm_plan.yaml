# A grower's field from a boundary file (plan): 0.47 ha, irregular, with a pond inside it and a
# pylon by its east edge, each a no-fly zone grown by 2 m. The field frame is derived from the
# boundary (x along its dominant edge, the bounding box from (0, 0)); the simulator's ground truth
# is a synthetic world filling the boundary. The same field is given as farm_geojson.yaml,
# farm_kml.yaml and farm_plan.yaml: the three resolve to the same area.
name: farm-plan
budget_s: 1500.0
area:
  file: ../fields/farm.plan       # its survey polygon; the pond and the pylon from its geofence
  exclusion_margin_m: 2.0         # each no-fly zone grown by this much
  takeoff_latlon_deg: [47.4512600, 8.6842000]
world:
  synthetic: {seed: 3, regime: patchy}
failsafe:
  geofence_margin_m: 3.0
