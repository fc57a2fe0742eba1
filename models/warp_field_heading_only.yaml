# The heading_only ablation of the shipped warp field, trained the same way
# (models/warp_field_heading_only.safetensors): the same imagery, poses, teacher and
# optimisation as models/warp_field_default.yaml, but the field is read from the centre of
# each pose's 60 m tile at the pose's heading, so it cannot tell where in its tile the camera
# stands. Reproduce it with the inputs of models/warp_field_default.yaml:
#   rewag warp-field train --imagery wf/yell_528.tif wf/yell_541.tif worlds/sim11/satellite.tif \
#     --config models/warp_field_heading_only.yaml --samples 14000 --epochs 6 --seed 0 \
#     --threads 2 --out wf/warp_field_heading_only.safetensors
# It is an ablation for `rewag eval-pairs` (which reads it through its own mask); the filter
# and `rewag db field` refuse it.
field:
  view:
    camera_height_m: 2.5
    width_px: 256
    height_px: 192
    hfov_deg: 90.0
    band_top_frac: 0.5
    band_bottom_frac: 0.86
    fill_value: 127
    backbone: efficientnet_lite0
  aerial_mpp: 0.5
  directions: 8
  dims: 112
  hidden: 192
  rows: 8
  columns: 16
  context: 0
  column_mix: 0
  row_affine: false
  color: true
  dropout: 0.0
samples: 14000
margin_m: 20.0
val_fraction: 0.08
val_samples: 1200
val_pool: 24
weight_decay: 0.0001
centred_projection: false
epochs: 6
batch: 64
lr: 0.002
temperature: 0.07
cosine_weight: 5.0
seed: 0
variant: heading_only
tile_size_m: 60.0
