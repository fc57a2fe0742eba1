# `rewag eval --config config/road_prior.yaml`: the fastest measured city setting (doc/city.md,
# "Road prior"). config/road_start.yaml (particles start on roads along the compass heading) plus
# a drivable-area penalty of 1 nat per update off the roads and measurement sigma 0.2.
# Needs the tile DB's drivable map (`rewag db drivable`).
localizer:
  init_on_drivable: true
  init_heading_tolerance_deg: 22.5
  measurement_sigma: 0.2
  drivable_penalty: 1.0
