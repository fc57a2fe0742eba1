# `rewag eval --config config/road_start.yaml`: the city setting of doc/city.md.
# Particles start on the tile DB's drivable map only (`rewag db drivable` adds it), on roads
# running within 22.5 deg of the compass heading, drawn from a scrambled Sobol sequence
# (quasi-random: the same distribution with even coverage), and the measurement sigma is 0.25.
# Results measured before 2026-12-17 (third session) used i.i.d. draws: add
# `init_sampler: random` to reproduce them.
localizer:
  init_on_drivable: true
  init_heading_tolerance_deg: 22.5
  init_sampler: sobol
  measurement_sigma: 0.25
