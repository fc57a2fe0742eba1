"""
The versions of each training aerial a warp field is distilled on, and what its teacher sees.

Every aerial is used in its 8 rotations / mirror images (`dihedral`) and ``count`` appearance
versions of each:

* ``appearance: fixed`` (the default): the gain / gamma pairs of ``PHOTOMETRIC``;
* ``appearance: random``: a satellite's randomization, drawn once per image, orientation and
  version from a seed: exposure, white balance, gamma, haze, blur, noise and JPEG
  (`augment.photometric`, ranges from ``randomization``), and a coarser sensor (the aerial
  resampled to ``coarsen`` times its pixel size and back).

``teacher: version`` gives the teacher the same version the field reads; ``teacher: clean``
gives it the unaltered aerial (only rotated), so the field learns to predict what a camera
would see from a satellite image that renders the place differently.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from rewag_ros.base.config import check_ranges, param
from rewag_ros.base.errors import ConfigError, check_registry
from rewag_ros.train.augment import RandomizationConfig, photometric

PHOTOMETRIC = ((1.0, 1.0), (0.8, 1.2), (1.2, 0.85))      # (gain, gamma) versions of each image
APPEARANCES = {
    'fixed': 'the gain / gamma pairs of PHOTOMETRIC',
    'random': 'a seeded satellite randomization per image, orientation and version',
}
TEACHER_VIEWS = {
    'version': 'the version the field reads',
    'clean': 'the unaltered aerial',
}


@dataclass(frozen=True)
class AerialVersions:
    """Which versions of each training aerial the field reads and its teacher sees."""

    appearance: Literal['fixed', 'random'] = param(
        'fixed', "'fixed': the gain / gamma pairs (1, 1), (0.8, 1.2), (1.2, 0.85); 'random': "
        'a seeded satellite randomization per image, orientation and version')
    count: int = param(3, 'appearance versions per image and orientation (fixed: at most 3)',
                       (1, 32))
    teacher: Literal['version', 'clean'] = param(
        'version', "what the teacher warps: 'version', the version the field reads; "
        "'clean', the unaltered aerial")
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    coarsen: tuple[float, float] = param(
        (1.0, 2.0), "random: the aerial is resampled to a pixel this many times its own "
        'and back (a coarser sensor; 1 = unchanged)')

    def __post_init__(self):
        check_ranges(self)
        check_registry(APPEARANCES, self.appearance, 'versions.appearance')
        check_registry(TEACHER_VIEWS, self.teacher, 'versions.teacher')
        if self.appearance == 'fixed' and self.count > len(PHOTOMETRIC):
            raise ConfigError(f'versions.count: {self.count} fixed versions asked, there are '
                              f"{len(PHOTOMETRIC)}; use appearance: random for more")
        lo, hi = self.coarsen
        if not 1.0 <= lo <= hi <= 8.0:
            raise ConfigError(f'versions.coarsen: {self.coarsen}; need 1 <= low <= high <= 8')


def dihedral(gray: np.ndarray) -> list[np.ndarray]:
    """Return the 8 rotations / mirror images of an image: k quarter turns, then mirrored."""
    return [np.ascontiguousarray(np.rot90(g, k)) for g in (gray, gray[:, ::-1]) for k in range(4)]


def fixed_version(img: np.ndarray, version: int) -> np.ndarray:
    """Gain / gamma version ``version`` of ``PHOTOMETRIC`` of a uint8 image."""
    gain, gamma = PHOTOMETRIC[version]
    return np.clip(255.0 * (img / 255.0) ** gamma * gain, 0, 255).astype(np.uint8)


def random_version(img: np.ndarray, rng: np.random.Generator,
                   cfg: AerialVersions) -> np.ndarray:
    """Return a satellite-randomized copy of a uint8 aerial, ``(S, S)`` gray or ``(S, S, 3)``."""
    rgb = img if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)
    f = rng.uniform(*cfg.coarsen)
    if f > 1.01:
        h, w = rgb.shape[:2]
        small = cv2.resize(rgb, (max(1, round(w / f)), max(1, round(h / f))),
                           interpolation=cv2.INTER_AREA)
        rgb = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    out = photometric(np.ascontiguousarray(rgb), rng, cfg.randomization)
    return out if img.ndim == 3 else out.mean(2).round().astype(np.uint8)


def aerial_version(oriented: np.ndarray, key: tuple[int, int, int], version: int,
                   cfg: AerialVersions) -> np.ndarray:
    """
    Return appearance ``version`` of an already rotated aerial, as the field reads it.

    ``key``: (seed, image index, orientation): with the version it seeds the random draw, so
    the same image, orientation and version always give the same pixels.
    """
    if cfg.appearance == 'fixed':
        return fixed_version(oriented, version)
    return random_version(oriented, np.random.default_rng([*key, version, 7]), cfg)


def teacher_view(oriented: np.ndarray, key: tuple[int, int, int], version: int,
                 cfg: AerialVersions) -> np.ndarray:
    """Return what the teacher warps for that version: the same version, or the clean aerial."""
    return oriented if cfg.teacher == 'clean' else aerial_version(oriented, key, version, cfg)


def versions_sheet(img: np.ndarray, cfg: AerialVersions, seed: int, path) -> None:
    """Write a PNG of one aerial as the teacher warps it and in each version the field reads."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    shown = [('teacher' if cfg.teacher == 'clean' else 'unaltered', img)]
    shown += [(f'version {p}', aerial_version(img, (seed, 0, 0), p, cfg))
              for p in range(cfg.count)]
    fig, ax = plt.subplots(1, len(shown), figsize=(2.4 * len(shown), 2.6))
    for a, (title, im) in zip(np.atleast_1d(ax), shown):
        a.imshow(im, cmap=None if im.ndim == 3 else 'gray', vmin=0, vmax=255)
        a.set_title(title, fontsize=9)
        a.axis('off')
    fig.suptitle(f'aerial versions ({cfg.appearance}; the teacher sees '
                 f"{'the clean aerial' if cfg.teacher == 'clean' else 'each version'})",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
