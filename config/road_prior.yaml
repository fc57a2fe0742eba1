# `rewag eval --config config/road_prior.yaml` (or `rewag demo --config ...`, or the node's
# `localizer.road_prior: always`): require the tile DB's drivable map (`rewag db drivable`) and
# refuse to start without it. The road prior itself is the default wherever the DB has that map
# (`road_prior: auto`): particles start on roads running within 22.5 deg of the compass heading,
# drawn from a scrambled Sobol sequence, and a particle off the roads loses 1 nat per update.
localizer:
  road_prior: always
