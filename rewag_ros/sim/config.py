"""
Configuration dataclasses of the simulator world, its renderers and the pair writer.

All are frozen dataclasses handled by `rewag_ros.base.config` (YAML overrides, unknown keys
rejected). Distances are metres, angles degrees, colours RGB in [0, 255] unless said otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from rewag_ros.base.config import param
from rewag_ros.base.errors import ConfigError


@dataclass(frozen=True)
class CityConfig:
    """Parameters of the procedural city generator."""

    block_min_m: float = 70.0           # spacing of grid streets (random in [min, max])
    block_max_m: float = 150.0
    main_every: int = 4                 # every N-th grid line is a wide main road
    node_jitter_m: float = 3.0          # grid nodes are moved by up to this much
    edge_drop_prob: float = 0.07        # grid street segments removed (irregular blocks)
    diagonals_per_km: float = 0.25      # straight diagonal avenues per km of city side
    curved_per_km: float = 0.12         # curved (arc) roads per km of city side
    river: bool = True                  # a meandering river across the city
    river_width_m: float = 45.0
    lakes_per_km2: float = 0.15
    centre_radius_m: float = 1500.0     # high-rise falloff radius around the centre
    min_height_m: float = 4.0
    max_height_m: float = 80.0
    park_prob: float = 0.10
    parking_prob: float = 0.07
    open_prob: float = 0.06
    perimeter_prob: float = 0.35        # blocks whose interior parcels are courtyards


@dataclass(frozen=True)
class OsmConfig:
    """OpenStreetMap import options."""

    default_levels: float = 4.0         # building:levels when a building has no height tag
    level_height_m: float = 3.0
    sampled_height_jitter: float = 0.5  # relative spread of sampled heights
    max_area_km2: float = 300.0         # refuse extracts larger than this (bounding box)
    bbox: tuple[float, float, float, float] | None = None  # (lon0, lat0, lon1, lat1) crop


@dataclass(frozen=True)
class WorldConfig:
    """A world: procedural city from (seed, size) or an OpenStreetMap extract."""

    kind: Literal['procedural', 'osm'] = 'procedural'
    seed: int = 0
    size_km: float = 1.0                # side of the square procedural city
    osm_file: str | None = None
    geo_origin: tuple[float, float] = (47.3769, 8.5417)  # (lat, lon) of the ENU origin
    mpp: float = 0.25                   # raster resolution of the world chunks
    chunk_px: int = 256                 # chunk side in pixels (64 m at 0.25 m/px)
    cache_chunks: int = 160             # chunks kept in memory (8 bytes/px each)
    city: CityConfig = field(default_factory=CityConfig)
    osm: OsmConfig = field(default_factory=OsmConfig)

    def __post_init__(self):
        if not 0.2 <= self.size_km <= 40.0:
            raise ConfigError(f'size_km must be in [0.2, 40], got {self.size_km}')
        if not 0.05 <= self.mpp <= 2.0:
            raise ConfigError(f'mpp must be in [0.05, 2] m/px, got {self.mpp}')
        if self.chunk_px < 32 or self.cache_chunks < 16:
            raise ConfigError('chunk_px must be >= 32 and cache_chunks >= 16')

    @property
    def chunk_m(self) -> float:
        """Side of one chunk in metres."""
        return self.chunk_px * self.mpp


@dataclass(frozen=True)
class Conditions:
    """Capture conditions of one renderer: sun, season and colour response."""

    sun_azimuth_deg: float = 135.0      # compass bearing of the sun
    sun_elevation_deg: float = 50.0
    season: Literal['summer', 'spring', 'autumn', 'winter'] = 'summer'
    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gamma: float = 1.0
    noise_std: float = 0.0              # additive sensor noise, in 0-255 units
    shadow_strength: float = 0.45       # 0 = no shadow, 1 = black shadows


def _sat_conditions() -> Conditions:
    return Conditions(sun_azimuth_deg=160.0, sun_elevation_deg=42.0, season='spring',
                      gain=(0.94, 0.98, 1.06), gamma=1.08, noise_std=3.0, shadow_strength=0.5)


def _ground_conditions() -> Conditions:
    return Conditions(sun_azimuth_deg=220.0, sun_elevation_deg=35.0, season='summer',
                      gain=(1.03, 1.0, 0.95), gamma=0.95, noise_std=1.5, shadow_strength=0.35)


@dataclass(frozen=True)
class SatelliteConfig:
    """Satellite renderer: capture conditions (different from the drive's by default)."""

    conditions: Conditions = field(default_factory=_sat_conditions)
    max_shadow_m: float = 70.0          # longest shadow cast (limits the margin rendered)
    seed: int = 11                      # seed of the sensor noise pattern


RenderConfig = SatelliteConfig  # the satellite render configuration, by its generic name


@dataclass(frozen=True)
class CameraConfig:
    """Ground camera: 'pinhole' (HFOV) or 'equirect' (360 deg x 180 deg, north-aligned)."""

    model: Literal['pinhole', 'equirect'] = 'pinhole'
    width: int = 256
    height: int = 192
    hfov_deg: float = 90.0
    height_m: float = 2.0
    max_distance_m: float = 180.0
    lod_distance_m: float = 45.0        # samples beyond read the 4x coarser chunks (0: never)
    near_step_m: float = 0.25           # ray-march step near the camera
    step_growth: float = 0.012          # step grows as this fraction of the distance
    conditions: Conditions = field(default_factory=_ground_conditions)
    sky_top: tuple[int, int, int] = (92, 140, 205)
    sky_horizon: tuple[int, int, int] = (198, 214, 228)
    fog: float = 0.55                   # haze fraction at max_distance_m
    seed: int = 7

    def __post_init__(self):
        if self.width < 8 or self.height < 8:
            raise ConfigError(f'camera resolution {self.width}x{self.height} is too small')
        if not 1.0 <= self.hfov_deg < 179.0:
            raise ConfigError(f'hfov_deg must be in [1, 179), got {self.hfov_deg}')
        if not 0.2 <= self.height_m <= 50.0:
            raise ConfigError(f'height_m must be in [0.2, 50], got {self.height_m}')


def panorama_camera(width: int = 512, height: int = 256) -> CameraConfig:
    """Return the default north-aligned equirectangular panorama camera (VIGOR-like)."""
    return CameraConfig(model='equirect', width=width, height=height)


@dataclass(frozen=True)
class PairsConfig:
    """VIGOR-layout training pairs written from a world."""

    count: int = param(1000, 'number of panoramas', (1, None))
    seed: int = param(0, 'sampling seed')
    city: str | None = param(None, "city name in the VIGOR layout (none: 'Sim<world seed>')")
    # On a half-side stride grid: the shipped model's satellite footprint (120 m around its
    # 60 m DB tiles), at twice its resolution (0.47 m/px).
    tile_size_m: float = param(120.0, 'side of a satellite image (m)', (1e-3, None))
    sat_px: int = param(256, 'side of a satellite image (px)', (16, None))
    pano_width: int = param(512, 'panorama width (px; 2:1 equirectangular)', (16, None))
    pano_height: int = param(256, 'panorama height (px)', (8, None))
    on_road_fraction: float = param(0.8, 'fraction of panoramas taken on roads', (0.0, 1.0))
    test_fraction: float = param(0.2, 'fraction of panoramas in the test split', (0.0, 0.999))
    jpeg_quality: int = param(92, 'JPEG quality of the written images', (1, 100))
    margin_m: float = param(30.0, 'keep panoramas this far inside the world bounds (m)',
                            (0.0, None))
    region: tuple[float, float, float, float] | None = param(
        None, 'sample only in (xmin, ymin, xmax, ymax) of the map frame (m)')
    satellite: SatelliteConfig = field(default_factory=SatelliteConfig)
    camera: CameraConfig = field(default_factory=panorama_camera)

    def __post_init__(self):
        if self.count < 1:
            raise ConfigError(f'count must be >= 1, got {self.count}')
        if not 0.0 <= self.test_fraction < 1.0 or not 0.0 <= self.on_road_fraction <= 1.0:
            raise ConfigError('test_fraction must be in [0, 1) and on_road_fraction in [0, 1]')
