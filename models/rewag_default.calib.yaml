# Measurement-model calibration (rewag calibrate); the node, rewag eval and the demo
# use it for the weights next to it. Reproduce: see `command`.
sigma: 0.32859282921788385
looks_per_update: 0.12691425972671372
true_mean: 0.6779853494465351
true_std: 0.06542027393968382
near_mean: 0.3812910729153858
near_std: 0.179230075288569
far_mean: 0.271977514769969
far_std: 0.18006380668611902
samples:
  'true': 400
  near: 1200
  far: 20000
  sequences: 48
  sequence_updates: 3746
  autocorrelation_time_updates: 7.879335246908537
  drive_true_mean: 0.7074666210679765
  drive_far_mean: 0.22154738193889414
  drive_sigma: 0.29887478174391885
model_identity: 5da94067780001df-fcfd0c90e3f07283
command: rewag calibrate --weights models/rewag_default.safetensors --data ../data18/calib_pairs
  --bag ../data18/calib_drive71 ../data18/calib_drive72 ../data18/calib_drive73 --db
  ../data18/calib_db_rewag --hypotheses 16 --offset-m 150.0 900.0 --max-queries 0
  --seed 0
format_version: 1
effective_sigma: 0.9223651197154433
