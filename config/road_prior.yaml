# `rewag eval --config config/road_prior.yaml`: the fastest measured city setting (doc/city.md,
# "Road prior"). config/road_start.yaml (particles start on roads along the compass heading,
# Sobol-drawn) plus a drivable-area penalty of 1 nat per update off the roads and measurement
# sigma 0.2. Needs the tile DB's drivable map (`rewag db drivable`). Results measured before
# 2026-12-17 (third session) used i.i.d. draws: add `init_sampler: random` to reproduce them.
localizer:
  init_on_drivable: true
  init_heading_tolerance_deg: 22.5
  init_sampler: sobol
  measurement_sigma: 0.2
  drivable_penalty: 1.0
