backbone: tiny
pretrained: false
variant: heading_only
tile_size_m: 60.0
sat_footprint_m: 120.0
sat_px: 128
ground_w: 128
ground_h: 96
ground_hfov_deg: 90.0
heads: 8
channels: 16
mean:
- 0.485
- 0.456
- 0.406
std:
- 0.229
- 0.224
- 0.225
head_chunk: 2048
head: linear
pose_features: products
