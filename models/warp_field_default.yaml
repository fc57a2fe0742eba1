# The shipped warp field (models/warp_field_default.safetensors): the view-warp matcher
# distilled from aerial imagery alone (no ground photographs). Reproduce it with
#   rewag sim world --size-km 0.6 --seed 11 --geotiff-mpp 0.5 --out worlds/sim11
#   rewag warp-field train --imagery wf/yell_528.tif wf/yell_541.tif worlds/sim11/satellite.tif \
#     --config models/warp_field_default.yaml --samples 14000 --epochs 6 --seed 0 --threads 2 \
#     --out wf/warp_field_default.safetensors
# where wf/yell_528.tif and wf/yell_541.tif are the two Yellowstone orthophoto crops of the
# deepforest wheel, written as GeoTIFFs by the recipe in doc/model.md.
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
