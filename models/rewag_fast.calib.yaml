# Measurement-model calibration (rewag calibrate); the node, rewag eval and the demo
# use it for the weights next to it. Reproduce: see `command`.
sigma: 0.259175932855572
looks_per_update: 0.17721182729742116
true_mean: 0.7462760800123215
true_std: 0.05288039899284104
near_mean: 0.5719640803337097
near_std: 0.11638531344107242
far_mean: 0.5472810898520053
far_std: 0.10050424755160511
samples:
  'true': 400
  near: 1200
  far: 20000
  sequences: 48
  sequence_updates: 3746
  autocorrelation_time_updates: 5.642964215484687
  drive_true_mean: 0.7695509229098095
  drive_far_mean: 0.5313777363974973
  drive_sigma: 0.23499658539826385
model_identity: 7d317ea8e99536f1-cb9ef992a351d460
command: rewag calibrate --weights models/rewag_fast.safetensors --data ../calib/pairs
  --bag ../calib/drive71 ../calib/drive72 ../calib/drive73 --db ../calib/db_fast --hypotheses
  16 --offset-m 150.0 900.0 --max-queries 0 --seed 0
format_version: 1
effective_sigma: 0.6156704627450897
