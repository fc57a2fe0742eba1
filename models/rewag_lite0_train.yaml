# Training recipe of the EfficientNet-Lite0 models (ImageNet backbone, frozen; only the 1x1
# reduce convs and the SAFA heads train, on cached backbone features of randomized crops).
# Reproduce commands: doc/model.md ("Real imagery").
model:
  backbone: efficientnet_lite0
  pretrained: true
  head: linear
  tile_size_m: 60.0
  sat_footprint_m: 120.0
  sat_px: 128
  ground_w: 128
  ground_h: 96
  ground_hfov_deg: 90.0
  heads: 8
  channels: 16
freeze_backbone: true
feature_headings: 4
batch_size: 64
lr: 0.003
weight_decay: 0.0001
epochs_triplet: 10
epochs_trinomial: 5
pano_width: 512
max_val_pairs: 200
augment: false
seed: 0
threads: 1
