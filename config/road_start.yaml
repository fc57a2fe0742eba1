# `rewag eval --config config/road_start.yaml`: the city setting without the road penalty, the
# cleaner ablation of the network (doc/city.md). Particles start on the tile DB's drivable map
# only (`rewag db drivable` adds it), on roads running within 22.5 deg of the compass heading,
# drawn from a scrambled Sobol sequence (the same distribution with even coverage). The
# measurement model is the weights' calibration, as in the defaults (the city results of
# doc/results.md used a hand-set sigma 0.25).
localizer:
  init_on_drivable: true
  init_heading_tolerance_deg: 22.5
  init_sampler: sobol
