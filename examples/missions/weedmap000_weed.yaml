# WeedMap field 000 flown with the weed-seeking objective: expected weed newly seen per second
# of flight (README: "The weed-seeking objective"); the mission ends by itself once the whole
# field has been seen.
name: weedmap000-weed
seed: 0
budget_s: 2400.0
field:
  image: ../../../shared/data/weedmap/000_gt.png
  gsd_m: 0.0104
planner:
  kind: ipp
  objective: weed
