# Measurement-model calibration (rewag calibrate); the node, rewag eval and the demo
# use it for the weights next to it. Reproduce: see `command`.
sigma: 0.28786151586046116
looks_per_update: 0.14394943794979762
true_mean: 0.7139923749864101
true_std: 0.032617338143513454
near_mean: 0.6744818481306235
near_std: 0.05320866589073964
far_mean: 0.6167961886197328
far_std: 0.0721004569111228
samples:
  'true': 400
  near: 1200
  far: 20000
  sequences: 48
  sequence_updates: 3746
  autocorrelation_time_updates: 6.946883671395439
  drive_true_mean: 0.7256125225223833
  drive_far_mean: 0.6118542774278597
  drive_sigma: 0.27629731767844234
model_identity: d551d86b2668fa6d-6cf31e10be24338f
command: rewag calibrate --weights models/rewag_fast_wag.safetensors --data ../calib/pairs
  --bag ../calib/drive71 ../calib/drive72 ../calib/drive73 --db ../calib/db_fast_wag
  --hypotheses 16 --offset-m 150.0 900.0 --max-queries 0 --seed 0
format_version: 1
effective_sigma: 0.758714914403904
