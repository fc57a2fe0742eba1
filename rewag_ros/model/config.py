"""`ModelConfig`: everything that defines the network and what its inputs must look like."""

from __future__ import annotations

from dataclasses import dataclass

from rewag_ros.base.config import param
from rewag_ros.base.errors import ConfigError

VARIANTS = ('rewag', 'heading_only', 'wag')
# SAFA head activation between its two layers: 'relu' (an MLP per pose) or 'linear' (SAFA's
# original head: the embedding is then affine in the pose, see `RewagModel.ground_similarity`).
HEAD_ACTIVATIONS = ('relu', 'linear')
# Which pose entries (dx, dy, cos psi, sin psi) each variant sees; the others are zeroed.
POSE_MASKS = {
    'rewag': (1.0, 1.0, 1.0, 1.0),
    'heading_only': (0.0, 0.0, 1.0, 1.0),
    'wag': (0.0, 0.0, 0.0, 0.0),
}


@dataclass(frozen=True)
class ModelConfig:
    """
    Resolved network configuration (stored in every weights file).

    Geometry: the satellite branch sees a ``sat_footprint_m`` square, north-up, centred on the
    tile centre, resampled to ``sat_px``; the ground branch sees a rectilinear (pinhole) view with
    ``ground_hfov_deg`` horizontal FOV, principal point at the centre, horizon at the centre row,
    ``ground_w`` x ``ground_h`` pixels. Pose offsets are normalised by ``tile_size_m / 2``.
    """

    backbone: str = 'tiny'
    pretrained: bool = False
    variant: str = 'rewag'
    tile_size_m: float = 60.0
    sat_footprint_m: float = 120.0
    sat_px: int = 128
    ground_w: int = 128
    ground_h: int = 96
    ground_hfov_deg: float = 90.0
    heads: int = 8
    channels: int = 16
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    head_chunk: int = 2048
    head: str = param('relu', "SAFA head activation between its two layers: 'relu' or "
                      "'linear' (embedding affine in the pose: a few numbers per particle)")

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ConfigError(f'variant {self.variant!r} unknown; valid: {list(VARIANTS)}')
        if self.head not in HEAD_ACTIVATIONS:
            raise ConfigError(f'head {self.head!r} unknown; valid: {list(HEAD_ACTIVATIONS)}')
        for name in ('sat_px', 'ground_w', 'ground_h'):
            if getattr(self, name) % 16 or getattr(self, name) < 32:
                raise ConfigError(f'{name} must be a multiple of 16 and >= 32 '
                                  f'(got {getattr(self, name)})')
        if not 10.0 <= self.ground_hfov_deg < 170.0:
            raise ConfigError(f'ground_hfov_deg must be in [10, 170), got {self.ground_hfov_deg}')
        if self.tile_size_m <= 0 or self.sat_footprint_m <= 0:
            raise ConfigError('tile_size_m and sat_footprint_m must be positive')
        if self.heads < 1 or self.channels < 1 or self.head_chunk < 1:
            raise ConfigError('heads, channels and head_chunk must be >= 1')

    @property
    def ground_feat_hw(self) -> tuple[int, int]:
        """(h, w) of the ground feature map (output stride 16)."""
        return self.ground_h // 16, self.ground_w // 16

    @property
    def sat_feat_hw(self) -> tuple[int, int]:
        """(h, w) of the satellite feature map (output stride 16)."""
        return self.sat_px // 16, self.sat_px // 16

    @property
    def embedding_dim(self) -> int:
        """D = heads x channels."""
        return self.heads * self.channels
