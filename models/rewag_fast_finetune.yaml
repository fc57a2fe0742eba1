# Fine-tuning config of models/rewag_fast.safetensors (stage 2): `rewag train --init-weights
# <stage-1 file>` on worlds 43-74, the default's stage-2 data (doc/model.md). The stage-1
# weights came from models/rewag_fast_train.yaml.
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
lr: 0.0015
weight_decay: 0.0001
epochs_triplet: 5
epochs_trinomial: 5
steps_per_epoch: 0
pano_width: 512
max_train_pairs: 0
max_val_pairs: 300
augment: true
seed: 0
threads: 1
