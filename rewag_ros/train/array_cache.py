"""
On-disk cache of the decoded training images, shared by concurrent training processes.

`VigorPairs` decodes every panorama and satellite tile into one uint8 array. Three variants
trained side by side would hold three private copies (about 400 kB per panorama at 512 px, so
8.6 GB each for 22,000 panoramas). With a cache directory the first process decodes into an
``.npy`` file under an exclusive ``flock`` and every process (itself included) maps it
read-only: the page cache then holds one copy for all of them. The file name carries a hash
of everything that determines the content (image paths with their byte sizes and modification
times, output sizes, crop), so a regenerated data set or a changed model input size never
reuses a stale array.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rewag_ros.base.errors import DataError

__all__ = ['cached_array', 'content_key', 'file_stamps']


def content_key(*parts) -> str:
    """Short stable hash of JSON-serialisable ``parts`` (paths are stringified)."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def file_stamps(paths) -> list[tuple[str, int, int]]:
    """``(path, size, mtime_ns)`` of each file: what a cache key needs to notice a rewrite."""
    out = []
    for p in paths:
        st = Path(p).stat()
        out.append((str(p), st.st_size, st.st_mtime_ns))
    return out


def cached_array(cache_dir: str | Path | None, name: str, key: str, shape: tuple[int, ...],
                 fill: Callable[[np.ndarray], None], dtype=np.uint8) -> np.ndarray:
    """
    Return a ``dtype`` array of ``shape`` filled by ``fill(out)``, shared via a file if cached.

    Without a cache directory this is ``fill`` on a fresh in-memory array. With one, the array
    is ``cache_dir/<name>_<key>.npy``, created once (atomically, under a lock so concurrent
    callers wait instead of decoding twice) and returned as a read-only memory map.
    """
    if cache_dir is None:
        out = np.zeros(shape, dtype)
        fill(out)
        return out
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_dir / f'{name}_{key}.npy'
    with open(cache_dir / f'{name}_{key}.lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():
            tmp = cache_dir / f'{name}_{key}.partial.npy'
            out = np.lib.format.open_memmap(tmp, mode='w+', dtype=dtype, shape=shape)
            fill(out)
            out.flush()
            del out
            os.replace(tmp, path)      # readers never see a half-written file
    arr = np.load(path, mmap_mode='r', allow_pickle=False)
    if arr.shape != tuple(shape) or arr.dtype != np.dtype(dtype):
        raise DataError(f'cache file {path} holds {arr.dtype}{arr.shape}, expected '
                        f'{np.dtype(dtype)}{tuple(shape)}; delete it and rerun')
    return arr
