"""
`RewagModel`: the pose-aware Siamese network (ground branch + satellite branch).

Ground: backbone (run once per frame, `ground_base`) -> 1x1 conv to C channels -> pose-aware
SAFA (`ground_head`, per particle). Satellite: its own backbone -> 1x1 conv -> SAFA without
pose (`embed_satellite`). Both give L2-normalised D = K*C embeddings; similarity = cosine.
The variant only masks the pose entries (`POSE_MASKS`): same code path for all three.
"""

from __future__ import annotations

import hashlib
import warnings

import numpy as np
import torch
from torch import nn

from rewag_ros.base.config import config_hash, to_dict
from rewag_ros.base.errors import ShapeError
from rewag_ros.model import preprocess
from rewag_ros.model.affine_kernel import affine_cosine
from rewag_ros.model.backbone import build_backbone
from rewag_ros.model.config import POSE_FEATURES, POSE_MASKS, ModelConfig
from rewag_ros.model.relu_kernel import relu_cosine
from rewag_ros.model.safa import PoseSAFA


def _check_images(x: torch.Tensor, hw: tuple[int, int], what: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise ShapeError(f'{what}: expected a torch tensor, got {type(x).__name__}')
    if x.ndim != 4 or x.shape[1] != 3 or tuple(x.shape[2:]) != tuple(hw):
        raise ShapeError(f'{what}: expected (B, 3, {hw[0]}, {hw[1]}), got {tuple(x.shape)}')
    if not x.is_floating_point():
        raise ShapeError(f'{what}: expected a float tensor, got {x.dtype}')
    return x.float()


def _as_poses(poses, what: str) -> torch.Tensor:
    poses = torch.as_tensor(poses)
    if poses.ndim != 2 or poses.shape[1] != 4:
        raise ShapeError(f'{what}: poses must be (P, 4) = (dx/(s/2), dy/(s/2), cos, sin), '
                         f'got {tuple(poses.shape)}')
    if not poses.is_floating_point():
        raise ShapeError(f'{what}: poses must be float, got {poses.dtype}')
    return poses.float()


def pose_features(poses: torch.Tensor, kind: str) -> torch.Tensor:
    """
    Compute the ground head's pose input: ``(P, 4) -> (P, F)``, F = ``POSE_FEATURES[kind]``.

    Polynomial in (dx, dy, cos, sin), so a masked entry stays masked: ``wag``'s zero pose
    gives zeros, ``heading_only``'s only heading terms.
    """
    if kind == 'raw':
        return poses
    dx, dy, c, s = poses.unbind(1)
    c2, s2 = c * c - s * s, 2.0 * c * s
    cols = [dx, dy, c, s, dx * c, dx * s, dy * c, dy * s, c2, s2]
    if kind == 'harmonics':        # cos, sin of k psi by the angle-sum rule: no constant term
        c3, s3 = c2 * c - s2 * s, s2 * c + c2 * s
        cols += [c3, s3, c3 * c - s3 * s, s3 * c + c3 * s, dx * c2, dx * s2, dy * c2, dy * s2]
    return torch.stack(cols, 1)


# Model fields added after weights were shipped, with their defaults: at the default a field is
# left out of the identity, so files written before it existed keep theirs.
_LATER_FIELDS = {'head': 'relu', 'pose_features': 'raw', 'sat_backbone': ''}


class RewagModel(nn.Module):
    """Pose-aware Siamese network; see the module docstring and ``doc/model.md``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.ground_backbone = build_backbone(cfg.backbone, cfg.pretrained, cfg.mean, cfg.std)
        if cfg.sat_backbone:
            self.sat_backbone = build_backbone(cfg.sat_backbone, False, cfg.mean, cfg.std)
        else:
            self.sat_backbone = build_backbone(cfg.backbone, cfg.pretrained, cfg.mean, cfg.std)
        self.ground_reduce = nn.Conv2d(self.ground_backbone.out_channels, cfg.channels, 1)
        self.sat_reduce = nn.Conv2d(self.sat_backbone.out_channels, cfg.channels, 1)
        gh, gw = cfg.ground_feat_hw
        sh, sw = cfg.sat_feat_hw
        linear = cfg.head == 'linear'
        self.ground_safa = PoseSAFA(gh * gw, cfg.heads, pose_dim=POSE_FEATURES[cfg.pose_features],
                                    linear=linear)
        self.sat_safa = PoseSAFA(sh * sw, cfg.heads, pose_dim=0, linear=linear)
        self.register_buffer('pose_mask', torch.tensor(POSE_MASKS[cfg.variant]),
                             persistent=False)

    # ----------------------------------------------------------------- preprocessing
    def prepare_ground(self, image: np.ndarray, K: np.ndarray | None = None) -> torch.Tensor:
        """Pinhole ``(H, W, 3)`` uint8 RGB + ``K (3, 3) | None`` -> ``(3, h, w)`` float."""
        return preprocess.prepare_ground(image, K, self.cfg)

    def prepare_satellite(self, tile: np.ndarray) -> torch.Tensor:
        """North-up ``(H, H, 3)`` uint8 tile covering ``sat_footprint_m`` -> ``(3, s, s)``."""
        return preprocess.prepare_satellite(tile, self.cfg)

    # ----------------------------------------------------------------- branches
    def ground_base(self, images: torch.Tensor) -> torch.Tensor:
        """``images (B, 3, ground_h, ground_w)`` -> base features ``(B, C, h/16, w/16)``."""
        x = _check_images(images, (self.cfg.ground_h, self.cfg.ground_w), 'ground_base')
        return self.ground_reduce(self.ground_backbone(x))

    def _check_base(self, base: torch.Tensor, what: str) -> torch.Tensor:
        want = (self.cfg.channels, *self.cfg.ground_feat_hw)
        if not isinstance(base, torch.Tensor) or base.ndim != 4 or tuple(base.shape[1:]) != want:
            got = tuple(base.shape) if isinstance(base, torch.Tensor) else type(base).__name__
            raise ShapeError(f'{what}: base must be (B, {want[0]}, {want[1]}, {want[2]}) from '
                             f'ground_base, got {got}')
        return base

    def masked_poses(self, poses: torch.Tensor) -> torch.Tensor:
        """Zero the pose entries the variant does not use: ``(P, 4) -> (P, 4)``."""
        return poses * self.pose_mask

    def pose_input(self, poses: torch.Tensor) -> torch.Tensor:
        """Give the ground head's input: the masked pose's features, ``(P, 4) -> (P, F)``."""
        return pose_features(self.masked_poses(poses), self.cfg.pose_features)

    def ground_head_reference(self, base: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        """
        Materialising SAFA path (training and tests): ``(B,C,h,w), (P,4) -> (P, D)``.

        B == P pairs frame i with pose i; B == 1 uses the one frame for every pose.
        """
        base = self._check_base(base, 'ground_head')
        poses = _as_poses(poses, 'ground_head')
        if base.shape[0] not in (1, poses.shape[0]):
            raise ShapeError(f'ground_head: base has {base.shape[0]} frames but there are '
                             f'{poses.shape[0]} poses (need 1 frame or one per pose)')
        return self.ground_safa(base, self.pose_input(poses))

    def ground_head(self, base: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        """
        Pose-aware ground embeddings ``(P, D)`` for ``base (B, C, h, w)``, ``poses (P, 4)``.

        With one frame (B == 1) and no autograd this uses the exact fast path in chunks of
        ``cfg.head_chunk`` poses (memory-bounded for P = 30,000); otherwise the reference path.
        """
        base = self._check_base(base, 'ground_head')
        poses = _as_poses(poses, 'ground_head')
        if base.shape[0] != 1 or torch.is_grad_enabled():
            return self.ground_head_reference(base, poses)
        pre = self.ground_safa.precompute(base)
        out = []
        for s in range(0, poses.shape[0], self.cfg.head_chunk):
            e = self.ground_safa.fast_unnormalised(pre, self.pose_input(
                poses[s:s + self.cfg.head_chunk]))                     # (p, D)
            out.append(e / e.norm(dim=1, keepdim=True).clamp_min(1e-12))
        return torch.cat(out) if out else poses.new_zeros(0, self.cfg.embedding_dim)

    def embed_ground(self, images: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        """Full ground network for paired ``images (P, 3, h, w)`` and ``poses (P, 4)``."""
        return self.ground_head_reference(self.ground_base(images), poses)

    def embed_satellite(self, tiles: torch.Tensor) -> torch.Tensor:
        """``tiles (B, 3, sat_px, sat_px)`` -> L2-normalised ``(B, D)``."""
        x = _check_images(tiles, (self.cfg.sat_px, self.cfg.sat_px), 'embed_satellite')
        return self.sat_safa(self.sat_reduce(self.sat_backbone(x)))

    # ----------------------------------------------------------------- filter fast path
    @torch.no_grad()
    def ground_similarity(self, base: torch.Tensor, poses: torch.Tensor, tile_emb,
                          tile_idx=None) -> torch.Tensor:
        """
        Cosine similarity ``(P,)`` of one frame under P poses against their tiles.

        ``base (1, C, h, w)`` from `ground_base`; ``poses (P, 4)``; ``tile_emb`` either
        ``(P, D)`` (one row per pose) or ``(T, D)`` with ``tile_idx (P,)`` int indices into it
        (float16 accepted, e.g. straight from the tile DB's memmap). Exact: the per-frame SAFA
        terms are computed once and only the pose-dependent part runs per pose, in
        cache-sized chunks of ``cfg.head_chunk``; only the rows of tiles in use are read.
        """
        base = self._check_base(base, 'ground_similarity')
        if base.shape[0] != 1:
            raise ShapeError(f'ground_similarity: base must hold one frame, got {base.shape[0]}')
        poses = _as_poses(poses, 'ground_similarity')
        p, k, c = poses.shape[0], self.cfg.heads, self.cfg.channels
        with warnings.catch_warnings():      # read-only memmaps are only read here
            warnings.filterwarnings('ignore', message='The given NumPy array is not writable')
            tile_emb = torch.as_tensor(tile_emb)
        if tile_emb.ndim != 2 or tile_emb.shape[1] != k * c:
            raise ShapeError(f'ground_similarity: tile_emb must be (T, {k * c}), '
                             f'got {tuple(tile_emb.shape)}')
        if tile_idx is None:
            if tile_emb.shape[0] != p:
                raise ShapeError(f'ground_similarity: tile_emb has {tile_emb.shape[0]} rows, '
                                 f'expected one per pose ({p}) or pass tile_idx')
            tile_idx = torch.arange(p)
        tile_idx = torch.as_tensor(tile_idx)
        if tile_idx.shape != (p,) or tile_idx.is_floating_point():
            raise ShapeError(f'ground_similarity: tile_idx must be ({p},) integer, '
                             f'got {tuple(tile_idx.shape)} {tile_idx.dtype}')
        tile_idx = tile_idx.long()
        if p and (int(tile_idx.min()) < 0 or int(tile_idx.max()) >= tile_emb.shape[0]):
            raise ShapeError('ground_similarity: tile_idx out of range of tile_emb')
        if tile_emb.shape[0] > p:      # a whole DB: read only the rows in use
            mark = torch.zeros(tile_emb.shape[0], dtype=torch.bool)  # O(P + T) dedup, no sort
            mark[tile_idx] = True
            used = mark.nonzero().squeeze(1)
            remap = torch.empty(tile_emb.shape[0], dtype=torch.long)
            remap[used] = torch.arange(used.numel())
            tile_idx = remap[tile_idx]
            tile_emb = tile_emb.index_select(0, used)
        pre = self.ground_safa.precompute(base)
        if self.cfg.head == 'linear':
            return self._affine_similarity(pre, poses, tile_emb, tile_idx)
        return relu_cosine(self.pose_input(poses), pre, tile_emb.float(), tile_idx,
                           self.cfg.head_chunk)

    def _affine_similarity(self, pre, poses: torch.Tensor, tile_emb: torch.Tensor,
                           tile_idx: torch.Tensor) -> torch.Tensor:
        """
        Exact cosine for the linear head: ``e(x) = e0 + x J``, ``poses (P, 4) -> (P,)``.

        ``x`` are the head's inputs (F, `pose_input`), made from ``poses`` in the compiled
        loop (`rewag_ros.model.affine_kernel`). Per tile in use: ``a = e0.t / |t|``,
        ``b = J t / |t|`` (F); per frame: ``|e0|^2``, ``g = J e0`` (F), ``G = J J^T`` (F, F);
        per pose:
        ``cos = (a + x.b) / sqrt(|e0|^2 + 2 x.g + x G x^T)``: a few numbers per particle.
        """
        e0, jac = self.ground_safa.affine(pre)                          # (D,), (F, D)
        t = tile_emb.float()                                             # (U, D)
        ej = torch.cat([e0[None], jac])                                  # (1 + F, D)
        # (U, 1 + F): normalising the U x (1 + F) products, not the U x D rows
        ab = (t @ ej.T).div_(torch.linalg.vector_norm(t, dim=1, keepdim=True).clamp_min(1e-12))
        # (a + p.b) / sqrt(|e0 + p J|^2) per pose, in one compiled pass over the poses
        return torch.from_numpy(affine_cosine(
            poses.numpy(), self.pose_mask.numpy(), self.cfg.pose_features, tile_idx.numpy(),
            ab.numpy(), (ej @ ej.T).numpy()))

    # ----------------------------------------------------------------- identity
    @property
    def identity(self) -> str:
        """``'<config hash>-<weights hash>'``: changes whenever config or weights change."""
        h = hashlib.sha256()
        for name, t in sorted(self.state_dict().items()):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
        cfg = to_dict(self.cfg)
        for name, default in _LATER_FIELDS.items():
            if cfg[name] == default:
                del cfg[name]
        return f'{config_hash(cfg)}-{h.hexdigest()[:16]}'
