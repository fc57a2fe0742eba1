"""
Safetensors files too large to hold in memory: written in place, read through a memory map.

A field map of a city holds gigabytes of table and imagery. `SafetensorsWriter` lays the
file out first (header, then every tensor's bytes, zero-filled), hands out each tensor as a
writable memory map to fill a block at a time, and renames the ``.partial`` file into place
only once it is complete, so a failed or interrupted build leaves nothing a later step would
read. `open_mapped` reads such a file (or any safetensors file) without loading it: each
tensor is a copy-on-write map of its bytes, so pages are read when a lookup touches them.
Both follow the safetensors layout exactly (8-byte little-endian header length, a JSON header
with ``dtype``, ``shape`` and ``data_offsets`` per tensor and ``__metadata__``, then the
data), so the `safetensors` package reads the files too.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Self

import numpy as np
import torch

# safetensors dtype -> (numpy dtype of the raw bytes, torch dtype)
DTYPES = {
    'F32': (np.float32, torch.float32), 'F16': (np.int16, torch.float16),
    'BF16': (np.int16, torch.bfloat16), 'U8': (np.uint8, torch.uint8),
    'I64': (np.int64, torch.int64), 'I32': (np.int32, torch.int32),
}
NAMES = {torch_dtype: name for name, (_, torch_dtype) in DTYPES.items()}
_ALIGN = 64                       # header padded so every tensor starts on a 64-byte boundary
_MAX_HEADER = 100 * 2 ** 20


def data_bytes(specs: dict[str, tuple[torch.dtype, tuple]]) -> int:
    """Bytes of data a file of ``specs`` (name -> (torch dtype, shape)) holds."""
    return sum(_nbytes(dtype, shape) for dtype, shape in specs.values())


def _nbytes(dtype: torch.dtype, shape: tuple) -> int:
    return math.prod(shape) * torch.empty(0, dtype=dtype).element_size()


class SafetensorsWriter:
    """
    Lay out ``path`` with ``specs`` (name -> (torch dtype, shape)); fill, then `commit`.

    Use as a context manager: leaving it by an exception removes the partial file.
    """

    def __init__(self, path: str | Path, specs: dict[str, tuple[torch.dtype, tuple]],
                 metadata: dict[str, str]):
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + '.partial')
        header, offset = {'__metadata__': dict(metadata)}, 0
        self._spans = {}
        # sorted by name: one layout for one set of specs
        for name in sorted(specs):
            dtype, shape = specs[name]
            if dtype not in NAMES:
                raise ValueError(f'{name}: dtype {dtype} has no safetensors name')
            size = _nbytes(dtype, shape)
            header[name] = {'dtype': NAMES[dtype], 'shape': list(shape),
                            'data_offsets': [offset, offset + size]}
            self._spans[name] = (dtype, tuple(shape), offset)
            offset += size
        raw = json.dumps(header, separators=(',', ':')).encode()
        raw += b' ' * ((-len(raw) - 8) % _ALIGN)
        self._data_start, self.size = 8 + len(raw), 8 + len(raw) + offset
        with open(self.partial, 'wb') as f:
            f.write(len(raw).to_bytes(8, 'little'))
            f.write(raw)
            f.truncate(self.size)           # zeros, and sparse on disk until written
        self._maps: dict[str, np.memmap] = {}

    def tensor(self, name: str) -> torch.Tensor:
        """Return the tensor ``name`` as a writable map of its bytes in the file."""
        dtype, shape, offset = self._spans[name]
        if name not in self._maps:
            raw = DTYPES[NAMES[dtype]][0]
            self._maps[name] = np.memmap(self.partial, dtype=raw, mode='r+',
                                         offset=self._data_start + offset,
                                         shape=shape if math.prod(shape) else (0,))
        return torch.from_numpy(self._maps[name]).view(dtype).view(shape)

    def commit(self) -> Path:
        """Flush every map, sync the file and rename it to ``path``."""
        for m in self._maps.values():
            m.flush()
        self._maps.clear()
        with open(self.partial, 'rb+') as f:
            os.fsync(f.fileno())
        self.partial.replace(self.path)
        return self.path

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._maps.clear()
            self.partial.unlink(missing_ok=True)


def open_mapped(path: str | Path) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    """
    ``(metadata, tensors)`` of a safetensors file, each tensor a copy-on-write memory map.

    Raises `ValueError` naming what is wrong with a file that is not a complete safetensors
    file (a short or oversized header, bad JSON, an unknown dtype, offsets that do not tile
    the data or leave the file).
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, 'rb') as f:
        head = f.read(8)
        n = int.from_bytes(head, 'little') if len(head) == 8 else -1
        if n <= 0 or n > _MAX_HEADER or 8 + n > size:
            raise ValueError(f'header length {n} does not fit a file of {size} bytes')
        try:
            header = json.loads(f.read(n))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f'header is not JSON ({exc})') from exc
    if not isinstance(header, dict):
        raise ValueError('header is not a JSON object')  # noqa: TRY004 (one error type)
    meta = header.pop('__metadata__', None) or {}
    spans, tensors = [], {}
    for name, spec in header.items():
        try:
            raw, dtype = DTYPES[spec['dtype']]
            shape = tuple(int(s) for s in spec['shape'])
            begin, end = (int(o) for o in spec['data_offsets'])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f'tensor {name!r}: bad entry {spec!r} ({exc})') from exc
        if end - begin != math.prod(shape) * np.dtype(raw).itemsize or 8 + n + end > size:
            raise ValueError(f'tensor {name!r}: {shape} {spec["dtype"]} does not match its '
                             f'bytes {begin}:{end} in a file of {size}')
        spans.append((begin, end))
        if begin == end:
            tensors[name] = torch.empty(shape, dtype=dtype)
            continue
        arr = np.memmap(path, dtype=raw, mode='c', offset=8 + n + begin, shape=shape)
        tensors[name] = torch.from_numpy(arr).view(dtype)
    spans.sort()
    if [b for b, _ in spans] != [0] + [e for _, e in spans[:-1]] \
            or 8 + n + (spans[-1][1] if spans else 0) != size:
        raise ValueError('the tensors\' offsets do not tile the data to the end of the file')
    return meta, tensors
