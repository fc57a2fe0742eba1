"""
Tabulating a warp field by bands of rows, so a map's memory is that of one band.

`rewag_ros.model.field_table.FieldTable` holds ``z: (H + 2m, W + 2m, K, D)``, the field's
MLP output per cell and direction bin. Computed at once, a city's frozen backbone features
alone would take tens of GB (232 float32 channels per 4 m cell). `tabulate` instead runs
the backbone and the MLP over one band of ``tile_px`` aerial rows at a time and writes each
band straight into ``z``, which may be a memory map of the field map's file. Within a band
the aerial runs through the backbone in the tiles `WarpField.frozen` uses (``tile_px``
square, ``halo_px`` of surroundings), so the numbers are those of one `frozen` pass.

With ``basis_dims`` the stored vectors are projected on the first principal directions of
the field's vectors. They are fitted on a sample: the whole map when it is one band, else
up to `SAMPLE_BANDS` bands spread over it, computed once more in a first pass.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch

from rewag_ros.base.errors import ConfigError, ModelError, ShapeError

STORAGE = {'auto': None, 'float16': torch.float16, 'bfloat16': torch.bfloat16}
PRECISION = {'auto': None, 'float32': torch.float32, 'bfloat16': torch.bfloat16}
SAMPLE_BANDS = 3                  # bands a basis is fitted on (evenly spread over the map)
BASIS_SAMPLES = 200_000           # field vectors a basis is fitted on
_MLP_ROWS = 64                    # cell rows per MLP call
# surroundings each backbone tile sees (cut off again): the taps' receptive field ends within
# it, so tiled taps equal one pass's (on a real 0.5 m/px GeoTIFF: 192 px exact, 176 px 4e-5,
# 128 px 4e-2 of the largest tap); each interior tile costs (1 + 2 * 192 / 2048)^2
HALO_PX = 192


@functools.lru_cache(maxsize=1)
def _cpu_has_bf16() -> bool:
    try:
        flags = Path('/proc/cpuinfo').read_text()
    except OSError:              # not Linux: keep the portable float16
        return False
    return 'avx512_bf16' in flags or 'amx_bf16' in flags


def storage_dtype(storage: str) -> torch.dtype:
    """Return the torch dtype of a `FieldTableConfig.storage` (``'auto'``: for this CPU)."""
    if storage == 'auto':
        return torch.bfloat16 if _cpu_has_bf16() else torch.float16
    return STORAGE[storage]


def aerial_dtype(precision: str) -> torch.dtype:
    """Return the dtype of a `FieldTableConfig.aerial_precision` (``'auto'``: this CPU's)."""
    if precision == 'auto':
        return torch.bfloat16 if _cpu_has_bf16() else torch.float32
    return PRECISION[precision]


def fit_basis(vectors: torch.Tensor, n: int, samples: int = BASIS_SAMPLES) -> torch.Tensor:
    """First ``n`` eigenvectors ``(D, n)`` of the second moment of the non-zero ``(N, D)``."""
    if n > vectors.shape[1]:
        raise ConfigError(f'basis_dims {n} exceeds the field\'s {vectors.shape[1]} dims')
    flat = _nonzero_sample(vectors, samples)
    m = flat.double().T @ flat.double()
    _, vec = torch.linalg.eigh(m)                                        # ascending
    return vec[:, -n:].flip(1).float().contiguous()


def _nonzero_sample(vectors: torch.Tensor, samples: int) -> torch.Tensor:
    """At most ``samples`` evenly spaced non-zero rows of ``(N, D)``: deterministic."""
    flat = vectors[vectors.abs().amax(1) > 0]
    if len(flat) > samples:
        flat = flat[torch.linspace(0, len(flat) - 1, samples).long()]
    return flat


def _region(image: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    """Rows ``r0:r1``, columns ``c0:c1`` of ``image`` edge-padded on its right and bottom."""
    s = image.shape[0]
    part = np.asarray(image[r0:min(r1, s), c0:min(c1, s)])
    pad = ((0, r1 - min(r1, s)), (0, c1 - min(c1, s))) + ((0, 0),) * (image.ndim - 2)
    return np.pad(part, pad, mode='edge') if any(p[1] for p in pad) else part


def band_taps(field, image: np.ndarray, r: int, tile_px: int = 2048, halo_px: int = HALO_PX,
              dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """
    Frozen taps ``(232, rows, n / 8)`` of the band of padded rows ``r : r + tile_px``.

    ``dtype``: the backbone's arithmetic (`WarpField.taps`); the taps are float32 either way.
    """
    n = image.shape[0] + (-image.shape[0]) % 16                         # padded side
    parts = []
    for c in range(0, n, tile_px):
        r0, c0 = max(r - halo_px, 0), max(c - halo_px, 0)
        r1, c1 = min(r + tile_px + halo_px, n), min(c + tile_px + halo_px, n)
        t = field.taps(_region(image, r0, r1, c0, c1), dtype)          # (232, h', w')
        rows, cols = min(tile_px, n - r) // 8, min(tile_px, n - c) // 8
        dr, dc = (r - r0) // 8, (c - c0) // 8
        parts.append(t[:, dr:dr + rows, dc:dc + cols])
    return torch.cat(parts, 2)


def image_bands(field, image: np.ndarray, tile_px: int = 2048, halo_px: int = HALO_PX,
                dtype: torch.dtype = torch.float32):
    """``(h, w, band_rows, taps_of)`` of an aerial for `tabulate`: its taps band by band."""
    n = image.shape[0] + (-image.shape[0]) % 16

    def taps_of(y: int) -> torch.Tensor:
        return band_taps(field, image, y * 8, tile_px, halo_px, dtype)
    return n // 8, n // 8, tile_px // 8, taps_of


@torch.no_grad()
def tabulate(field, bands: tuple, z: torch.Tensor, margin: int, basis_dims: int = 0,
             progress: bool = False, dtype: torch.dtype = torch.float32) -> torch.Tensor | None:
    """
    Fill ``z: (h + 2 margin, w + 2 margin, K, D)`` (zeros) with the field, band by band.

    ``bands``: ``(h, w, band_rows, taps_of)``, where ``taps_of(y)`` gives the frozen taps
    ``(232, rows, w)`` of the cell rows from ``y`` (`image_bands`: an aerial at the field's
    ``aerial_mpp``, read a band at a time, so it may be a memory map). ``dtype``: the MLP's
    arithmetic (bfloat16: CPU autocast, its output back in float32). Returns the basis
    ``(dims, D)`` the vectors were projected on, or None (``basis_dims`` 0).
    """
    from tqdm import tqdm
    fc = field.cfg
    h, w, band_rows, taps_of = bands
    d = basis_dims or fc.dims
    if tuple(z.shape) != (h + 2 * margin, w + 2 * margin, fc.directions, d):
        raise ShapeError(f'z: expected {(h + 2 * margin, w + 2 * margin, fc.directions, d)}, '
                         f'got {tuple(z.shape)}')
    starts = list(range(0, h, band_rows))
    if fc.context and len(starts) > 1:
        raise ModelError(f'field table: a field with context convs tabulates aerials of at '
                         f'most {band_rows * 8} px; this one has {h} cell rows')

    def vectors(y: int):
        """Yield the band's MLP output by chunks of rows: ``(row0, (rows, w, K, dims))``."""
        enc = field.encode(taps_of(y)[:, :min(band_rows, h - y), :w]).permute(1, 2, 0)
        for i in range(0, enc.shape[0], _MLP_ROWS):
            with torch.autocast('cpu', dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
                v = field.mlp(enc[i:i + _MLP_ROWS])
            yield y + i, v.float().view(-1, w, fc.directions, fc.dims)

    basis = None
    if basis_dims:
        if len(starts) == 1:      # the whole map: the sample of a one-pass build
            sample = torch.cat([v.reshape(-1, fc.dims) for _, v in vectors(0)])
        else:                     # bands evenly spread, each chunk's share of the sample
            spread = np.linspace(0, len(starts) - 1, min(SAMPLE_BANDS, len(starts)))
            pick = sorted({starts[round(i)] for i in spread})
            share = -(-BASIS_SAMPLES // (len(pick) * -(-band_rows // _MLP_ROWS)))
            sample = torch.cat([_nonzero_sample(v.reshape(-1, fc.dims), share)
                                for y in tqdm(pick, desc='field basis', unit='band',
                                              disable=not progress)
                                for _, v in vectors(y)])
        basis = fit_basis(sample, basis_dims)
        del sample
    for y0 in tqdm(starts, desc='field table', unit='band', disable=not progress):
        for y, v in vectors(y0):
            v = v if basis is None else v @ basis
            z[margin + y:margin + y + v.shape[0], margin:margin + w] = v.to(z.dtype)
    return basis
