# Measurement-model calibration (rewag calibrate); the node, rewag eval and the demo
# use it for the weights next to it. Reproduce: see `command`.
sigma: 0.2770128191351809
looks_per_update: 0.10509137979836622
true_mean: 0.7261893850564957
true_std: 0.04199820364587553
near_mean: 0.654146273881197
near_std: 0.07045604076000958
far_mean: 0.5655927934467793
far_std: 0.09136628060039945
samples:
  'true': 400
  near: 1200
  far: 20000
  sequences: 48
  sequence_updates: 3746
  autocorrelation_time_updates: 9.515528313727081
  drive_true_mean: 0.7419660304153269
  drive_far_mean: 0.5398947723484332
  drive_sigma: 0.2614291038332772
model_identity: fdd38838341c3164-791aababc45bb5b6
command: rewag calibrate --weights models/rewag_fast_heading_only.safetensors --data
  ../calib/pairs --bag ../calib/drive71 ../calib/drive72 ../calib/drive73 --db ../calib/dbF_heading_only
  --hypotheses 16 --offset-m 150.0 900.0 --max-queries 0 --seed 0
format_version: 1
effective_sigma: 0.8545083679725457
