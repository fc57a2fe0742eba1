# Measurement-model calibration (rewag calibrate); the node, rewag eval and the demo
# use it for the weights next to it. Reproduce: see `command`.
sigma: 0.28318995214051484
looks_per_update: 0.11625102713559583
true_mean: 0.720053953230381
true_std: 0.042740611734150113
near_mean: 0.6481579078237215
near_std: 0.0724907041941105
far_mean: 0.5574967663504183
far_std: 0.09525542289202751
samples:
  'true': 400
  near: 1200
  far: 20000
  sequences: 48
  sequence_updates: 3746
  autocorrelation_time_updates: 8.60207453335956
  drive_true_mean: 0.7372784119827551
  drive_far_mean: 0.5150342008135755
  drive_sigma: 0.2657708320325515
model_identity: 051610143e13a847-5297143e65d40a68
command: rewag calibrate --weights models/rewag_heading_only.safetensors --data ../data18/calib_pairs
  --bag ../data18/calib_drive71 ../data18/calib_drive72 ../data18/calib_drive73 --db
  ../data18/calib_db_heading_only --hypotheses 16 --offset-m 150.0 900.0 --max-queries
  0 --seed 0
format_version: 1
effective_sigma: 0.8305761203881274
