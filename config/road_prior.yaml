# `rewag eval --config config/road_prior.yaml` (or `rewag demo --config ...`): the recommended
# city setting (doc/city.md). Particles start on roads running within 22.5 deg of the compass
# heading, drawn from a scrambled Sobol sequence; a particle off the roads loses 1 nat per update.
# The measurement model is the weights' calibration, as in the defaults (a hand-set sigma 0.2,
# which the city results of doc/results.md used, locked onto wrong places on a real street
# layout). Needs the tile DB's drivable map (`rewag db drivable`).
localizer:
  init_on_drivable: true
  init_heading_tolerance_deg: 22.5
  init_sampler: sobol
  drivable_penalty: 1.0
