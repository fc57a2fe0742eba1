"""
RGB image files: read and write ``(H, W, 3)`` uint8 RGB, or fail with a message naming the file.

OpenCV works in BGR and reports a failed read or write by a return value, not an exception;
here each becomes a `RewagError` subclass naming the file (``error``, `DataError` by default),
so no caller can drop a failed write silently or pass a channel-swapped image on.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rewag_ros.base.errors import DataError, RewagError, ShapeError


def read_rgb(path: str | Path, what: str = 'image') -> np.ndarray:
    """Read ``path`` as ``(H, W, 3)`` uint8 RGB; ``DataError`` naming it if unreadable."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f'cannot read {what} {path} (missing, not an image, or corrupt)')
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def write_rgb(path: str | Path, rgb: np.ndarray, what: str = 'image',
              jpeg_quality: int | None = None,
              error: type[RewagError] = DataError) -> Path:
    """
    Write ``rgb (H, W, 3)`` uint8 to ``path`` (format from its suffix); returns the path.

    ``jpeg_quality`` (1-100) sets the JPEG encoder's quality; a failed write raises ``error``
    naming ``what`` and the file.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ShapeError(f'write_rgb: {what} must be (H, W, 3) uint8, got {rgb.shape} '
                         f'{rgb.dtype}')
    params = [] if jpeg_quality is None else [int(cv2.IMWRITE_JPEG_QUALITY), int(jpeg_quality)]
    path = Path(path)
    try:
        ok = cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]), params)
    except cv2.error:                   # OpenCV raises, not returns, for an unknown suffix
        ok = False
    if not ok:
        raise error(f'cannot write {what} {path} (is the folder writable, the disk full, '
                    f'and the suffix an image format?)')
    return path
