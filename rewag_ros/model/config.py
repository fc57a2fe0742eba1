"""`ModelConfig`: everything that defines the network and what its inputs must look like."""

from __future__ import annotations

from dataclasses import dataclass

from rewag_ros.base.config import check_ranges, param
from rewag_ros.base.errors import ConfigError

VARIANTS = ('rewag', 'heading_only', 'wag')
# SAFA head activation between its two layers: 'relu' (an MLP per pose) or 'linear' (SAFA's
# original head: the embedding is then affine in the pose, see `RewagModel.ground_similarity`).
HEAD_ACTIVATIONS = ('relu', 'linear')
# What the ground head sees of a (masked) pose, and how many numbers that is. 'products' adds
# the pose in the camera's own frame (dx, dy times cos, sin: the tile centre's forward and
# lateral offset) and the second heading harmonic: with a linear head the embedding is then
# affine in these 10 numbers, still O(1) per particle, and no longer only in (dx, dy, cos, sin).
POSE_FEATURES = {'raw': 4, 'products': 10, 'harmonics': 18}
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

    backbone: str = param('tiny', 'backbone of the ground branch, and of the satellite '
                          'branch unless sat_backbone (registry in model.backbone)')
    pretrained: bool = param(False, 'start the backbone from its ImageNet / HED weights')
    sat_backbone: str = param('', "backbone of the satellite branch alone, trained from "
                              "scratch (registry in model.backbone; '': the same as backbone)")
    variant: str = param('rewag', "pose input: 'rewag' (dx, dy, heading), 'heading_only' or "
                         "'wag' (none)")
    tile_size_m: float = param(60.0, 'tile DB cell side (m); pose offsets are normalised by '
                               'half of it', (1e-3, None))
    sat_footprint_m: float = param(120.0, 'side of the satellite image around a tile centre (m)',
                                   (1e-3, None))
    sat_px: int = param(128, 'satellite image side (px; multiple of 16)', (32, None))
    ground_w: int = param(128, 'ground crop width (px; multiple of 16)', (32, None))
    ground_h: int = param(96, 'ground crop height (px; multiple of 16)', (32, None))
    ground_hfov_deg: float = param(90.0, 'horizontal FOV of the ground crop (deg)', (10.0, 170.0))
    heads: int = param(8, 'SAFA spatial-aware heads', (1, None))
    channels: int = param(16, 'channels per head (embedding D = heads x channels)', (1, None))
    mean: tuple[float, float, float] = param((0.485, 0.456, 0.406),
                                             'per-channel input normalisation mean (RGB)')
    std: tuple[float, float, float] = param((0.229, 0.224, 0.225),
                                            'per-channel input normalisation std (RGB)')
    head_chunk: int = param(2048, 'particles per batch of the pose head (memory bound)',
                            (1, None))
    head: str = param('relu', "SAFA head activation between its two layers: 'relu' or "
                      "'linear' (embedding affine in the pose: a few numbers per particle)")
    pose_features: str = param('raw', "what the ground head sees of the pose: 'raw' (dx, dy, "
                               "cos, sin), 'products' (+ dx cos, dx sin, dy cos, dy sin, "
                               "cos 2psi, sin 2psi) or 'harmonics' (products + cos, sin of "
                               "3psi and 4psi + dx, dy times cos 2psi, sin 2psi)")

    def __post_init__(self):
        check_ranges(self)
        if self.variant not in VARIANTS:
            raise ConfigError(f'variant {self.variant!r} unknown; valid: {list(VARIANTS)}')
        if self.head not in HEAD_ACTIVATIONS:
            raise ConfigError(f'head {self.head!r} unknown; valid: {list(HEAD_ACTIVATIONS)}')
        if self.pose_features not in POSE_FEATURES:
            raise ConfigError(f'pose_features {self.pose_features!r} unknown; valid: '
                              f'{list(POSE_FEATURES)}')
        for name in ('sat_px', 'ground_w', 'ground_h'):
            if getattr(self, name) % 16 or getattr(self, name) < 32:
                raise ConfigError(f'{name} must be a multiple of 16 and >= 32 '
                                  f'(got {getattr(self, name)})')
        if self.ground_hfov_deg >= 170.0:
            raise ConfigError(f'ground_hfov_deg must be below 170, got {self.ground_hfov_deg}')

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
