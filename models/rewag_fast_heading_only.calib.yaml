# Measurement-model calibration (rewag calibrate); the node, rewag eval and the demo
# use it for the weights next to it. Reproduce: see `command`.
sigma: 0.27868522740145507
looks_per_update: 0.10675125757520242
true_mean: 0.7251839661598205
true_std: 0.04627746229163911
near_mean: 0.6615537062038978
near_std: 0.06833464716203504
far_mean: 0.5886217736482621
far_std: 0.08574517169035999
samples:
  'true': 400
  near: 1200
  far: 20000
  sequences: 48
  sequence_updates: 3746
  autocorrelation_time_updates: 9.367571143558061
  drive_true_mean: 0.7314326320761662
  drive_far_mean: 0.5660231079621806
  drive_sigma: 0.27143852334925994
model_identity: fdd38838341c3164-225cf527c1c894fc
command: rewag calibrate --weights models/rewag_fast_heading_only.safetensors --data
  ../calib/pairs --bag ../calib/drive71 ../calib/drive72 ../calib/drive73 --db ../calib/db_fast_heading_only
  --hypotheses 16 --offset-m 150.0 900.0 --max-queries 0 --seed 0
format_version: 1
effective_sigma: 0.8529576098568554
