# Measurement-model calibration (rewag calibrate); the node, rewag eval and the demo
# use it for the weights next to it. Reproduce: see `command`.
sigma: 0.2839514806714882
looks_per_update: 0.13714362341493602
true_mean: 0.7183900354802608
true_std: 0.03639053803836611
near_mean: 0.6686993155876796
near_std: 0.060235600139189015
far_mean: 0.5914622213251889
far_std: 0.08360942706330834
samples:
  'true': 400
  near: 1200
  far: 20000
  sequences: 48
  sequence_updates: 3746
  autocorrelation_time_updates: 7.291625925431777
  drive_true_mean: 0.7350474185713965
  drive_far_mean: 0.5766118970693144
  drive_sigma: 0.26782296951374024
model_identity: 3c8e9b8dfc072cfa-caf02d7bd63e1159
command: rewag calibrate --weights models/rewag_wag.safetensors --data ../data18/calib_pairs
  --bag ../data18/calib_drive71 ../data18/calib_drive72 ../data18/calib_drive73 --db
  ../data18/calib_db_wag --hypotheses 16 --offset-m 150.0 900.0 --max-queries 0 --seed
  0
format_version: 1
effective_sigma: 0.7667544900711221
