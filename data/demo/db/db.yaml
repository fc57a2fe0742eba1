format: rewag-tile-db-1
grid:
  tile_size_m: 60.0
  nx: 17
  ny: 17
  x0: -510.0
  y0: -510.0
bounds:
- -510.0
- -510.0
- 510.0
- 510.0
frame:
  kind: enu_local
  crs: ENU local tangent plane at lat 47.3769, lon 8.5417 (WGS84)
  geo_origin:
  - 47.3769
  - 8.5417
metres_per_pixel: 0.9375
model:
  identity: 5da94067780001df-fcfd0c90e3f07283
  config_hash: 5da94067780001df
  variant: rewag
  backbone: tiny
  weights: /work/main/models/rewag_default.safetensors
  geometry:
    tile_size_m: 60.0
    sat_footprint_m: 120.0
    sat_px: 128
    embedding_dim: 128
source:
  type: World
overview:
  file: overview.png
  px_per_tile: 64
  bounds:
  - -510.0
  - -510.0
  - 510.0
  - 510.0
build:
  tile_size_m: 60.0
  batch_size: 32
  bounds: null
  min_valid_fraction: 0.5
  overview_max_px: 2048
  block_tiles: 8
  cover: full
  show_progress: true
  workers: 1
  seconds: 36.41537894300018
  render_seconds: 33.565021312999306
  embed_seconds: 2.8396425419996376
  models_in_build: 1
  tiles_per_second: 7.936207404359636
  num_tiles: 289
  num_valid: 289
  bytes_embeddings: 73984
