# Measurement-model calibration (rewag calibrate); the node, rewag eval and the demo
# use it for the weights next to it. Reproduce: see `command`.
sigma: 0.2651344609902585
looks_per_update: 0.11119843582928776
true_mean: 0.7397580151259899
true_std: 0.050699030695176284
near_mean: 0.5491716991613309
near_std: 0.121048878529691
far_mean: 0.5140043539587408
far_std: 0.10862727167016255
samples:
  'true': 400
  near: 1200
  far: 20000
  sequences: 48
  sequence_updates: 3746
  autocorrelation_time_updates: 8.992932252529195
  drive_true_mean: 0.7574734912377916
  drive_far_mean: 0.4708869917476346
  drive_sigma: 0.24662465906482323
model_identity: 7d317ea8e99536f1-2099ec0e9aaa5551
command: rewag calibrate --weights models/rewag_fast.safetensors --data ../calib/pairs
  --bag ../calib/drive71 ../calib/drive72 ../calib/drive73 --db ../calib/dbF_rewag
  --hypotheses 16 --offset-m 150.0 900.0 --max-queries 0 --seed 0
format_version: 1
effective_sigma: 0.7950910043945801
