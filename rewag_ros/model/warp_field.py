"""
Warp field: an aerial branch that predicts what the view-warp matcher would see, per pose.

The view-warp matcher (`rewag_ros.model.view_warp`) renders the aerial image into the camera's
view for every hypothesised pose and runs a CNN on it: it works on real photographs without
training, but costs one CNN pass per pose. The warp field moves that CNN off the per-pose path:

* the **aerial branch** runs once per aerial image: frozen ImageNet EfficientNet-Lite0 features
  of the top-down image (gray, or colour with ``color``; stages 3, 4 and 5, all at stride 8),
  then a small per-location MLP giving, at every ground point, ``directions``
  direction-binned ``dims``-vectors: "what a camera looking along compass bearing k sees of
  this point" in the teacher's feature space;
* **per pose**, the field is only *sampled* along the camera's ground rays (the same flat-ground
  geometry as `rewag_ros.model.view_warp.aerial_view`, ``rows`` x ``4 * columns`` rays in the
  pooled band), interpolated between direction bins by each ray's bearing and averaged per
  view column: ``(columns, dims)``, no CNN;
* the **ground descriptor** is the teacher's: the Lite0 stage-5 features of the camera crop in
  the pooled band, kept per column, projected on ``projection: (112, dims)``.

It is trained by distillation (`rewag_ros.train.warp_field_trainer`) on aerial imagery alone:
the target at a pose is the teacher's column features of the aerial warped to that pose, so no
ground photograph is needed, and real orthophotos can be the training data.

Poses follow `aerial_view`: ``(east_m, north_m)`` from the aerial image's centre, compass
``heading_rad`` (0 = north, clockwise).
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from torch import nn

from rewag_ros.base.config import check_ranges, from_dict, param, to_dict
from rewag_ros.base.errors import ConfigError, GeometryError, ModelError, ShapeError
from rewag_ros.model.field_bands import HALO_PX, band_taps
from rewag_ros.model.view_warp import ViewWarpConfig
from rewag_ros.model.weights import read_safetensors

STRIDE = 8                       # the field's cell, in aerial pixels
LITE0_TAPS = (4, 7, 10)          # last block of stages 3, 4, 5 (40 + 80 + 112 channels)
FROZEN_CHANNELS = 232
TEACHER_CHANNELS = 112
FORMAT = 'rewag-warp-field-1'
# what a field was trained to read (`DistillConfig.variant`): 'rewag', each pose; the
# 'heading_only' ablation, the centre of the pose's tile at its heading
FIELD_VARIANTS = ('rewag', 'heading_only')


@dataclass(frozen=True)
class WarpFieldConfig:
    """Geometry, resolution and head size of the warp field."""

    view: ViewWarpConfig = field(default_factory=ViewWarpConfig)
    aerial_mpp: float = param(0.5, 'resolution the aerial image is resampled to before the '
                              'frozen backbone (m/px)', (0.05, 5.0))
    directions: int = param(8, 'direction bins of the field (bearings of the viewing ray)',
                            (1, 64))
    dims: int = param(112, 'channels per direction bin = projected teacher channels (112: '
                      'all of them, the projection is a rotation)', (1, 112))
    hidden: int = param(192, 'width of the per-location MLP', (8, 4096))
    rows: int = param(8, 'ray rows sampled in the pooled band', (1, 64))
    columns: int = param(16, 'view columns of the descriptor (the teacher map width)', (1, 64))
    context: int = param(0, '3x3 conv layers over the frozen aerial features before the '
                         'per-location MLP (run once per aerial, so free per pose)', (0, 8))
    column_mix: int = param(0, 'residual 1-D conv blocks (kernel 3) across the view columns '
                            'of the sampled descriptor, so a column sees its neighbours',
                            (0, 8))
    row_affine: bool = param(False, 'learn a gain and an offset per ray row and channel, so '
                             'the field can depend on how far ahead a point is seen')
    color: bool = param(True, 'read aerials in colour (RGB); false: gray, so that '
                        'panchromatic orthophotos train it and colour aerials are greyed')
    dropout: float = param(0.0, 'dropout on the sampled aerial features while training, '
                           'so the MLP cannot lean on a few channels of its training places',
                           (0.0, 0.9))

    def __post_init__(self):
        check_ranges(self)


@functools.lru_cache(maxsize=8)
def ray_geometry(cfg: WarpFieldConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Forward / rightward distance (m) and bearing offset (rad) of the sampled rays.

    Returns three ``(rows, 4 * columns)`` arrays: `band_rays` with four rays per column.
    """
    return band_rays(cfg.view, cfg.rows, 4 * cfg.columns)


def check_poses(poses) -> np.ndarray:
    """``poses: (B, 3)`` east_m, north_m, heading_rad -> float32, or `ShapeError`."""
    poses = np.asarray(poses, dtype=np.float32)
    if poses.ndim != 2 or poses.shape[1] != 3 or not np.isfinite(poses).all():
        raise ShapeError(f'poses: expected a finite (B, 3) array (east_m, north_m, '
                         f'heading_rad), got shape {poses.shape}')
    return poses


def band_rays(view: ViewWarpConfig, rows: int, rays: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Forward / rightward distance (m) and bearing offset (rad) of ``rows`` x ``rays`` rays.

    Returns three ``(rows, rays)`` arrays: rows evenly spaced over the view's pooled band
    (between ``band_top_frac`` and ``band_bottom_frac`` of its height), rays evenly spaced
    across its width.
    """
    v = view
    top = v.height_px * v.band_top_frac
    bottom = v.height_px * v.band_bottom_frac
    step = (bottom - top) / rows
    below = top + step * (np.arange(rows) + 0.5) - v.height_px / 2   # px below the horizon
    if below.min() <= 0:
        raise GeometryError('WarpFieldConfig: the pooled band reaches the horizon; raise '
                            'view.band_top_frac above 0.5')
    right_px = v.width_px / rays * (np.arange(rays) + 0.5) - v.width_px / 2
    vv, uu = np.meshgrid(below, right_px, indexing='ij')
    fwd = v.camera_height_m * v.focal_px / vv
    return fwd, uu * fwd / v.focal_px, np.arctan2(uu, v.focal_px)


class WarpField(nn.Module):
    """Frozen Lite0 taps + per-location MLP; `field` once per aerial, `columns` per pose."""

    def __init__(self, cfg: WarpFieldConfig = WarpFieldConfig(),
                 backbone: nn.Module | None = None):
        super().__init__()
        self.cfg = cfg
        self.variant = 'rewag'           # `FIELD_VARIANTS`: set by the trainer or the file
        if backbone is None:
            from rewag_ros.model.backbone import EfficientNetLite0
            backbone = EfficientNetLite0(stages=5)
        # channels-last convolutions run the frozen backbone about 1.7 times as fast on a
        # CPU (the same numbers to float rounding, about 1e-6 relative)
        self.backbone = backbone.eval().to(memory_format=torch.channels_last)
        for p in self.backbone.parameters():
            p.requires_grad_(False)
        convs = []
        for i in range(cfg.context):
            convs += [nn.Conv2d(FROZEN_CHANNELS if i == 0 else cfg.hidden, cfg.hidden, 3,
                                padding=1), nn.ReLU()]
        self.context = nn.Sequential(*convs)
        width = cfg.hidden if cfg.context else FROZEN_CHANNELS
        self.column_mix = nn.ModuleList(
            nn.Sequential(nn.Conv1d(cfg.dims, cfg.hidden, 3, padding=1), nn.ReLU(),
                          nn.Conv1d(cfg.hidden, cfg.dims, 3, padding=1))
            for _ in range(cfg.column_mix))
        self.mlp = nn.Sequential(
            nn.Linear(width, cfg.hidden), nn.ReLU(),
            nn.Linear(cfg.hidden, cfg.hidden), nn.ReLU(),
            nn.Linear(cfg.hidden, cfg.directions * cfg.dims))
        # teacher feature space -> field space (set by the trainer; saved with the weights)
        self.register_buffer('projection', torch.zeros(TEACHER_CHANNELS, cfg.dims))
        if cfg.row_affine:
            self.row_gain = nn.Parameter(torch.ones(cfg.rows, 1, cfg.dims))
            self.row_bias = nn.Parameter(torch.zeros(cfg.rows, 1, cfg.dims))
        self.register_buffer('mean', torch.tensor((0.485, 0.456, 0.406)).view(1, 3, 1, 1))
        self.register_buffer('std', torch.tensor((0.229, 0.224, 0.225)).view(1, 3, 1, 1))

    def train(self, mode: bool = True):
        """Train the MLP; the backbone stays in eval mode (frozen batch-norm statistics)."""
        super().train(mode)
        self.backbone.eval()
        return self

    # ---- aerial side ---------------------------------------------------------------------
    @torch.no_grad()
    def frozen(self, image: np.ndarray, tile_px: int = 2048, halo_px: int = HALO_PX,
               dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, int]:
        """
        Aerial at ``cfg.aerial_mpp`` -> ``(232, S'/8, S'/8)`` taps, S'.

        ``image``: ``(S, S) uint8`` gray, or ``(S, S, 3) uint8`` RGB when ``cfg.color``. It is
        edge-padded to S' (a multiple of 16) on its right and bottom, so the field's pixel
        frame keeps the image's own origin. An image wider than ``tile_px`` runs through the
        backbone in tiles of that size, each with ``halo_px`` of its surroundings (cut off
        again), so memory stays that of one tile; a map's taps then differ from one pass
        only by what the backbone sees beyond the halo. ``dtype``: the backbone's arithmetic
        (`taps`).
        """
        image = np.asarray(image)
        want = '(S, S, 3) uint8 RGB' if self.cfg.color else '(S, S) uint8 gray'
        if image.ndim != (3 if self.cfg.color else 2) or image.dtype != np.uint8 \
                or image.shape[0] != image.shape[1] or (self.cfg.color and image.shape[2] != 3):
            raise ShapeError(f'warp field aerial: expected a square {want} image, '
                             f'got shape {image.shape} dtype {image.dtype}')
        side = image.shape[0]
        pad = (-side) % 16
        img = np.pad(image, ((0, pad), (0, pad)) + ((0, 0),) * (image.ndim - 2), mode='edge')
        n = img.shape[0]
        if n <= tile_px:
            return self.taps(img, dtype), n
        if tile_px % 16 or halo_px % 16:
            raise ShapeError(f'tile_px {tile_px} and halo_px {halo_px} must be multiples of 16')
        return torch.cat([band_taps(self, img, r, tile_px, halo_px, dtype)
                          for r in range(0, n, tile_px)], 1), n

    def taps(self, img: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """
        Return the taps ``(232, H/8, W/8)`` float32 of a padded image ``(H, W[, 3]) uint8``.

        ``dtype``: the backbone's arithmetic. ``torch.bfloat16`` (CPU autocast) runs it about
        three times as fast on a CPU with AVX512-BF16 or AMX, with taps within a cosine of
        about 0.999 of float32's; on other CPUs it is emulated and slower.
        """
        if dtype not in (torch.float32, torch.bfloat16):
            raise ConfigError(f'backbone dtype {dtype} unsupported; valid: float32, bfloat16')
        x = torch.from_numpy(np.ascontiguousarray(img)).float()
        x = x.permute(2, 0, 1)[None] if self.cfg.color else x[None, None].expand(1, 3, -1, -1)
        x = ((x / 255.0 - self.mean) / self.std).contiguous(memory_format=torch.channels_last)
        net = self._folded_backbone()
        with torch.autocast('cpu', dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
            y = F.relu6(net._bn0(net._conv_stem(x)), inplace=True)
            taps = []
            for i, block in enumerate(net._blocks[:LITE0_TAPS[-1] + 1]):
                y = block(y)
                if i in LITE0_TAPS:
                    taps.append(y)
            h, w = taps[0].shape[2:]
            taps = [t if t.shape[2] == h else
                    F.interpolate(t, size=(h, w), mode='bilinear', align_corners=False)
                    for t in taps]
            return torch.cat(taps, 1)[0].float()

    def _folded_backbone(self) -> nn.Module:
        """Return the frozen backbone with its batch norms folded (rebuilt if it changed)."""
        from rewag_ros.model.backbone import EfficientNetLite0, fold_batch_norms
        if not isinstance(self.backbone, EfficientNetLite0):
            return self.backbone
        key = (id(self.backbone),) + tuple(t._version for t in self.backbone.state_dict().values())
        cached = self.__dict__.get('_folded')        # a plain attribute: not in the state dict
        if cached is None or cached[0] != key:
            cached = (key, fold_batch_norms(self.backbone))
            self.__dict__['_folded'] = cached
        return cached[1]

    def encode(self, taps: torch.Tensor) -> torch.Tensor:
        """Frozen taps ``(232, h, w)`` -> the map `columns` samples (``context`` convs)."""
        return self.context(taps[None])[0] if self.cfg.context else taps

    def columns(self, taps: torch.Tensor, padded_side: int, side: int, east_m: torch.Tensor,
                north_m: torch.Tensor, heading_rad: torch.Tensor) -> torch.Tensor:
        """
        Sample the field along each pose's rays: poses ``(B,)`` -> ``(B, columns, dims)``.

        ``taps``: `encode` of `frozen` of an aerial of ``side`` px (``padded_side`` after
        padding), at ``cfg.aerial_mpp``; ray points outside the image contribute zeros.
        """
        cfg = self.cfg
        fwd, right, bearing = (torch.as_tensor(a, dtype=torch.float32)
                               for a in ray_geometry(cfg))
        s = torch.sin(heading_rad)[:, None, None]
        c = torch.cos(heading_rad)[:, None, None]
        east = east_m[:, None, None] + fwd * s + right * c              # (B, rows, 4 cols)
        north = north_m[:, None, None] + fwd * c - right * s
        px = side / 2 + east / cfg.aerial_mpp
        py = side / 2 - north / cfg.aerial_mpp
        grid = torch.stack([2 * px / padded_side - 1, 2 * py / padded_side - 1], -1)
        b = grid.shape[0]
        feats = F.grid_sample(taps[None].expand(b, -1, -1, -1), grid,
                              align_corners=False)                      # (B, 232, rows, 4c)
        if cfg.dropout:
            feats = F.dropout(feats, cfg.dropout, self.training)
        inside = ((px >= 0) & (px <= side) & (py >= 0) & (py <= side)).float()
        z = self.mlp(feats.permute(0, 2, 3, 1))                         # (B, rows, 4c, K*D)
        z = z.view(*z.shape[:3], cfg.directions, cfg.dims)
        k = ((heading_rad[:, None, None] + bearing) % (2 * math.pi)) / (2 * math.pi) \
            * cfg.directions
        k0 = k.floor()
        w1 = (k - k0)[..., None]
        k0 = k0.long() % cfg.directions
        k1 = (k0 + 1) % cfg.directions
        pick = functools.partial(_pick, z)
        z = pick(k0) * (1 - w1) + pick(k1) * w1                          # (B, rows, 4c, D)
        if cfg.row_affine:
            z = z * self.row_gain + self.row_bias
        z = z * inside[..., None]
        z = z.view(b, cfg.rows, cfg.columns, 4, cfg.dims).mean(dim=(1, 3))  # (B, cols, D)
        for block in self.column_mix:
            z = z + block(z.transpose(1, 2)).transpose(1, 2)
        return z

    @torch.no_grad()
    def aerial_descriptors(self, image: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """
        Describe the aerial ``image`` (as `frozen` takes it, at ``aerial_mpp``) from poses.

        ``poses: (B, 3)`` are east_m, north_m, heading_rad; returns ``(B, columns * dims)``,
        L2-normalised.
        """
        poses = check_poses(poses)
        taps, padded = self.frozen(image)
        taps = self.encode(taps)
        t = torch.from_numpy(poses)
        d = self.columns(taps, padded, image.shape[0], t[:, 0], t[:, 1], t[:, 2]).flatten(1)
        return F.normalize(d, dim=1).numpy()

    # ---- ground side (the teacher's features) ----------------------------------------------
    @torch.no_grad()
    def teacher_columns(self, views: np.ndarray) -> torch.Tensor:
        """Map ``views: (N, H, W, 3) uint8`` to ``(N, 112, w)`` band-pooled Lite0 stage 5."""
        v = self.cfg.view
        views = np.asarray(views)
        if views.ndim != 4 or views.shape[1:] != (v.height_px, v.width_px, 3) \
                or views.dtype != np.uint8:
            raise ShapeError(f'views: expected (N, {v.height_px}, {v.width_px}, 3) uint8, got '
                             f'shape {views.shape} dtype {views.dtype}')
        x = torch.from_numpy(np.ascontiguousarray(views)).permute(0, 3, 1, 2).float() / 255.0
        fm = self._folded_backbone()((x - self.mean) / self.std)
        rows = fm.shape[2]
        return fm[:, :, int(rows * v.band_top_frac):int(rows * v.band_bottom_frac)].mean(2)

    def project(self, teacher: torch.Tensor) -> torch.Tensor:
        """Teacher column features ``(N, 112, columns)`` -> field space ``(N, columns, dims)``."""
        return teacher.transpose(1, 2) @ self.projection

    def ground_descriptors(self, views: np.ndarray) -> np.ndarray:
        """Describe camera crops ``views: (N, H, W, 3) uint8``: ``(N, columns * dims)``."""
        d = self.project(self.teacher_columns(views)).flatten(1)
        return F.normalize(d, dim=1).numpy()


def _pick(z: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """``z: (B, R, C, K, D)``, ``k: (B, R, C)`` bin indices -> ``(B, R, C, D)``."""
    idx = k[..., None, None].expand(*k.shape, 1, z.shape[-1])
    return z.gather(3, idx)[..., 0, :]


def field_image(rgb: np.ndarray, mpp: float, target_mpp: float, color: bool) -> np.ndarray:
    """
    ``rgb: (S, S, 3) uint8`` at ``mpp`` -> the field's input at ``target_mpp``.

    ``(S', S')`` gray, or ``(S', S', 3)`` RGB with ``color`` (`WarpField.frozen` takes either).
    """
    import cv2
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] != rgb.shape[1]:
        raise ShapeError(f'aerial: expected a square (S, S, 3) image, got {rgb.shape}')
    side = max(16, round(rgb.shape[0] * mpp / target_mpp))
    img = np.ascontiguousarray(rgb) if color else cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    interp = cv2.INTER_AREA if side < rgb.shape[0] else cv2.INTER_LINEAR
    return cv2.resize(img, (side, side), interpolation=interp)


def save_field(model: WarpField, path: str | Path, extra: dict | None = None) -> Path:
    """Write ``model``'s trained tensors (not the frozen backbone) + config metadata."""
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()
             if not k.startswith('backbone.')}
    meta = {'format': FORMAT, 'warp_field_config': json.dumps(to_dict(model.cfg)),
            'variant': model.variant}
    meta.update({k: str(v) for k, v in (extra or {}).items()})
    path = Path(path)
    tmp = path.with_name(path.name + '.partial')
    save_file(state, str(tmp), metadata=meta)
    tmp.replace(path)
    return path


def load_field(path: str | Path, backbone: torch.nn.Module | None = None) -> WarpField:
    """Load a warp field written by `save_field` (the backbone: ImageNet Lite0 by default)."""
    path = Path(path)
    meta, state = read_safetensors(path, f'warp field weights {path} do not exist')
    if meta.get('format') != FORMAT:
        raise ModelError(f'{path}: not a warp field (format {meta.get("format")!r}); '
                         f'`rewag warp-field train` writes them')
    try:
        stored = json.loads(meta['warp_field_config'])
        # a field stored without the key was trained gray (the option did not exist yet)
        stored.setdefault('color', False)
        cfg = from_dict(WarpFieldConfig, stored)
    except (ConfigError, KeyError, json.JSONDecodeError) as exc:
        raise ModelError(f'{path}: stored warp field config is invalid: {exc}') from exc
    if backbone is None:
        from rewag_ros.model.backbone import build_backbone
        backbone = build_backbone('efficientnet_lite0', pretrained=True)
    model = WarpField(cfg, backbone)
    own = {k for k in model.state_dict() if not k.startswith('backbone.')}
    if set(state) != own:
        raise ModelError(f'{path}: tensors do not match the warp field: missing '
                         f'{sorted(own - set(state))[:6]}, unexpected '
                         f'{sorted(set(state) - own)[:6]}')
    model.load_state_dict(state, strict=False)
    # fields stored without the key read each pose (the ablation did not exist yet)
    model.variant = meta.get('variant', 'rewag')
    if model.variant not in FIELD_VARIANTS:
        raise ModelError(f'{path}: unknown field variant {model.variant!r}; valid: '
                         f'{list(FIELD_VARIANTS)}')
    return model.eval()
