# Training config of stage 1 of models/rewag_fast.safetensors (from scratch; the linear SAFA
# head on pose products: O(1) per particle) on worlds 11-42 + Helsinki, the default's stage-1
# data. Stage 2 fine-tunes with models/rewag_fast_finetune.yaml. Reproduce commands: doc/model.md.
model:
  backbone: tiny
  pretrained: false
  tile_size_m: 60.0
  sat_footprint_m: 120.0
  sat_px: 128
  ground_w: 128
  ground_h: 96
  ground_hfov_deg: 90.0
  heads: 8
  channels: 16
  head: linear
  pose_features: products
loss:
  alpha: 10.0
  alpha_p: 10.0
  alpha_n: 40.0
  alpha_semi: 10.0
  m_p: 0.8
  m_n: 0.4
  m_semi: 0.6
  pose_weight: 1.0
batch_size: 32
lr: 0.003
weight_decay: 0.0001
epochs_triplet: 16
epochs_trinomial: 7
steps_per_epoch: 0
pano_width: 512
max_train_pairs: 0
max_val_pairs: 300
augment: true
seed: 0
threads: 1
