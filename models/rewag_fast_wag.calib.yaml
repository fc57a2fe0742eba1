# Measurement-model calibration (rewag calibrate); the node, rewag eval and the demo
# use it for the weights next to it. Reproduce: see `command`.
sigma: 0.28653287785566306
looks_per_update: 0.1315666308647274
true_mean: 0.7156958848237991
true_std: 0.0356687564420997
near_mean: 0.6671110093096893
near_std: 0.058364750643308635
far_mean: 0.5951139083012938
far_std: 0.08126411103063629
samples:
  'true': 400
  near: 1200
  far: 20000
  sequences: 48
  sequence_updates: 3746
  autocorrelation_time_updates: 7.600711467850599
  drive_true_mean: 0.7296162229084091
  drive_far_mean: 0.573259007903706
  drive_sigma: 0.2728988066960915
model_identity: d551d86b2668fa6d-9f6df7b50cc73df2
command: rewag calibrate --weights models/rewag_fast_wag.safetensors --data ../calib/pairs
  --bag ../calib/drive71 ../calib/drive72 ../calib/drive73 --db ../calib/dbF_wag --hypotheses
  16 --offset-m 150.0 900.0 --max-queries 0 --seed 0
format_version: 1
effective_sigma: 0.7899536043257143
