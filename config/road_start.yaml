# `rewag eval --config config/road_start.yaml`: the city setting of doc/city.md.
# Particles start on the tile DB's drivable map only (`rewag db drivable` adds it), on roads
# running within 22.5 deg of the compass heading, and the measurement sigma is 0.25.
localizer:
  init_on_drivable: true
  init_heading_tolerance_deg: 22.5
  measurement_sigma: 0.25
