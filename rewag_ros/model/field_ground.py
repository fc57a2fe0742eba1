"""
Field ground: the camera side of a warp field behind the network's per-frame interface.

The `Localizer` runs ``model.ground_base(model.prepare_ground(image, K)[None])`` once per
frame and reads ``model.cfg`` for the camera crop (its size and field of view). `FieldGround`
gives a `WarpField` that interface, so the same frame path feeds a field map
(`rewag_ros.maps.field_map`) instead of the network's tile embeddings:

* ``prepare_ground``: the frame resampled to the field's view (``view.width_px`` x
  ``height_px`` at ``hfov_deg``, pinhole), uint8;
* ``ground_base``: the teacher's band-pooled Lite0 columns projected into the field's space,
  ``(B, columns, dims)``;
* ``teacher_descriptors``: the teacher's own descriptor of views, for the few poses a
  `rewag_ros.localization.mode_check.ModeCheck` re-scores on the imagery.

``identity`` names the field's trained tensors and config, so a field map built with other
weights is refused.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import torch

from rewag_ros.base.config import to_dict
from rewag_ros.base.errors import ConfigError
from rewag_ros.model.config import ModelConfig
from rewag_ros.model.preprocess import crop_coverage, ground_crop_uint8
from rewag_ros.model.warp_field import WarpField

# Per-update sigma of a warp field without a calibration: on five simulator worlds (doc/model.md)
# 0.4 localized 5 of 5 drives with and without a road map, 0.3 4-5 of 5 with more wrong locks,
# and the fitted calibration (about 0.9: the field's true scores lie near 0.3, far from the
# Gaussian's perfect match 1) 2 of 5.
UNCALIBRATED_FIELD_SIGMA = 0.4


def field_identity(field: WarpField) -> str:
    """``'warp-field-<hash>'`` of the field's config and trained tensors (not the backbone)."""
    h = hashlib.sha256(json.dumps(to_dict(field.cfg), sort_keys=True).encode())
    for name, t in sorted(field.state_dict().items()):
        if not name.startswith('backbone.'):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return f'warp-field-{h.hexdigest()[:16]}'


class FieldGround:
    """A warp field's ground side with the network's ``prepare_ground`` / ``ground_base``."""

    variant = 'field'

    def __init__(self, field: WarpField, tile_size_m: float = 60.0):
        if field.variant != 'rewag':
            raise ConfigError(f'a {field.variant!r} warp field is an ablation (`rewag eval-pairs '
                              f'--matcher warp-field-table`); the filter scores each particle '
                              f'at its pose: use a rewag field, e.g. the shipped one')
        self.field = field.eval()
        # the crop the camera frame is resampled to: the field's view (bag replay and the
        # node read it as they read the network's)
        self.cfg: ModelConfig = field.cfg.view.crop_config(tile_size_m=tile_size_m)
        self.identity = field_identity(field)
        # the last single view's digest and teacher columns: a ModeCheck describes again the
        # camera crop that ground_base has just described (one CNN pass, ~15 ms, per check)
        self._last: tuple[bytes, torch.Tensor] | None = None
        # the last prepared frame's digest and the view columns its camera saw (a camera
        # narrower than the view leaves the outer columns filled with its border pixels)
        self._seen: tuple[bytes, np.ndarray] | None = None

    def _teacher_columns(self, views: np.ndarray) -> tuple[torch.Tensor, list[bytes]]:
        """
        `WarpField.teacher_columns` of ``views (B, h, w, 3)``, reusing the last single view.

        Also returns the views' digests (`_unseen` reads them).
        """
        views = np.asarray(views)
        if views.ndim != 4:
            return self.field.teacher_columns(views), []        # raises its shape error
        keys = [_digest(v) for v in views]
        hit = [self._last is not None and k == self._last[0] for k in keys]
        todo = [i for i, h in enumerate(hit) if not h]
        fresh = iter(self.field.teacher_columns(views[todo]) if todo else ())
        cols = torch.stack([self._last[1] if h else next(fresh) for h in hit])
        if len(views) == 1:
            self._last = (keys[0], cols[0])
        return cols, keys

    def prepare_ground(self, image: np.ndarray, K: np.ndarray | None = None) -> np.ndarray:
        """
        Pinhole frame ``(H, W, 3)`` uint8 RGB + intrinsics ``K (3, 3)`` -> the view, uint8.

        A camera narrower than the view sees only its middle columns (`crop_coverage`): the
        others are left out of this view's `ground_base` and `teacher_descriptors`.
        """
        view = ground_crop_uint8(image, K, self.cfg)
        seen = crop_coverage(np.shape(image)[1::-1], K, self.cfg, self.field.cfg.columns)
        self._seen = None if seen.all() else (_digest(view), seen)
        return view

    def _unseen(self, key: bytes) -> torch.Tensor | None:
        """Return the unseen columns ``(columns,)`` of the view of digest ``key`` (None: all)."""
        if self._seen is None or key != self._seen[0]:
            return None
        return torch.from_numpy(~self._seen[1])

    @torch.no_grad()
    def ground_base(self, views) -> torch.Tensor:
        """Describe views ``(B, h, w, 3)`` uint8 as ground columns ``(B, columns, dims)``."""
        teacher, keys = self._teacher_columns(views)
        cols = self.field.project(teacher)
        for i, key in enumerate(keys):
            unseen = self._unseen(key)
            if unseen is not None:
                cols[i, unseen] = 0.0
        return cols

    @torch.no_grad()
    def teacher_descriptors(self, views) -> np.ndarray:
        """
        Describe views ``(B, h, w, 3)`` uint8 as the teacher does: ``(B, 112 * columns)``.

        The view-warp matcher's L2-normalised descriptor (`rewag_ros.model.view_warp`), on the
        field's own backbone: the camera crop and aerials warped into its view
        (`aerial_view`) compare by their dot product.
        """
        cols, keys = self._teacher_columns(views)                         # (B, 112, w)
        unseen = self._unseen(keys[0])
        if unseen is not None:     # the camera crop first: its views compare where it saw
            cols = cols.clone()    # not the cached columns of the last view
            cols[:, :, unseen] = 0.0
        return torch.nn.functional.normalize(cols.flatten(1), dim=1).numpy()


def _digest(view: np.ndarray) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(view).tobytes(), digest_size=16).digest()


def is_field_file(path) -> bool:
    """Whether ``path`` is a warp field's weights file (`save_field`), by its metadata."""
    from safetensors import safe_open

    from rewag_ros.model.warp_field import FORMAT
    try:
        with safe_open(str(path), framework='pt') as f:
            return (f.metadata() or {}).get('format') == FORMAT
    except Exception:   # noqa: BLE001 - unreadable: not a field; the model loader says why
        return False
