"""
Field table: a warp field tabulated once per aerial, scored per pose with scalar gathers.

`WarpField.columns` runs the field's MLP on every ray point of every pose (512 per pose) and
averages ``dims``-vectors per view column: exact, but 30,000 particles cost it minutes per
update. A particle filter needs a score per pose, not a descriptor, so the table reorders the
work:

* **once per aerial**: the MLP on every cell of the frozen features, ``z: (h, w, K, D)`` (the
  field's output per cell and direction bin; `WarpField.columns` instead interpolates the
  features between cells before its MLP), zero-padded by the rays' reach and stored in
  float16; and the norm of the per-pose column sums (below) at every pose of a grid
  (``norm_step_m``, ``norm_headings``), since it depends on the aerial and the pose, not on
  the camera frame;
* **once per camera frame**: the frame's projected ground columns ``g: (C, D)`` turn ``z`` into
  scalars, ``s[y, x, k, c] = z[y, x, k] . g[c]``, over the window of cells the poses reach;
* **per pose**: ``rows`` ray points per view column (one ray at each column's centre), each
  read at its cell and nearest direction bin. The pattern of those cells relative to the
  pose's own cell is precomputed for ``headings`` heading bins and ``phases`` x ``phases``
  positions inside a cell, so a pose costs ``rows * C`` gathers from ``s`` and one from the
  norm grid. The score is ``sum(s) / (|g| norm)``.

The score is the cosine of the ground descriptor with `descriptors` (the column sums over the
grid pose's norm). Poses are read at their heading bin and cell phase, and clamped to the
aerial. With the defaults this keeps the exact field's retrieval on the real development pairs
within a few queries and loses some of its pose accuracy (doc/model.md).

Poses follow `rewag_ros.model.warp_field`: ``(east_m, north_m)`` from the aerial image's
centre, compass ``heading_rad`` (0 = north, clockwise).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from rewag_ros.base.config import check_ranges, param
from rewag_ros.base.errors import ConfigError, ModelError, ShapeError
from rewag_ros.model.field_bands import (
    PRECISION,
    STORAGE,
    aerial_dtype,
    image_bands,
    storage_dtype,
    tabulate,
)
from rewag_ros.model.field_norm import norm_grid
from rewag_ros.model.field_points import point_scores, prefer_points
from rewag_ros.model.score_kernel import compile_kernel, gather_scores
from rewag_ros.model.warp_field import (
    FROZEN_CHANNELS,
    STRIDE,
    WarpField,
    WarpFieldConfig,
    band_rays,
    check_poses,
)


@dataclass(frozen=True)
class FieldTableConfig:
    """How finely a tabulated warp field reads its poses."""

    rows: int = param(4, 'ray points per view column and pose', (1, 64))
    headings: int = param(64, 'heading bins of the precomputed ray patterns', (4, 1024))
    phases: int = param(4, 'positions per cell side of the precomputed ray patterns (a power '
                        'of two)', (1, 32))
    norm_step_m: float = param(4.0, 'spacing of the poses whose norms are tabulated (m)',
                               (0.25, 100.0))
    norm_headings: int = param(16, 'heading bins of the tabulated norms', (1, 256))
    camera_height_m: float | None = param(
        None, "height of the robot's camera above the ground (m) for the ray patterns; unset: "
        "the field's own view (its training camera)", (0.1, 100.0))
    basis_dims: int = param(
        0, "store the field's vectors on their first N principal directions (uncentred, over "
        "the table's cells): N numbers instead of the field's dims per cell and direction, a "
        'table that many times smaller, scores approximated (0: keep every dim)', (0, 1024))
    storage: Literal['auto', 'float16', 'bfloat16'] = param(
        'auto', "type of the stored per-cell field: 'float16', or 'bfloat16', whose per-frame "
        'product runs in bfloat16 (several times faster on CPUs with AVX512-BF16 or AMX, '
        "slower on others); 'auto': bfloat16 on such a CPU, else float16")
    aerial_precision: Literal['auto', 'float32', 'bfloat16'] = param(
        'auto', "arithmetic of the tabulation (the frozen backbone and the field's MLP over the "
        "aerial): 'float32', or 'bfloat16' (about three times as fast on CPUs with AVX512-BF16 "
        "or AMX, within a cosine of 0.999 of float32's; emulated and slower on others); "
        "'auto': bfloat16 on such a CPU, else float32")

    def __post_init__(self):
        check_ranges(self)
        if self.storage not in STORAGE:
            raise ConfigError(f'storage {self.storage!r} unknown; valid: {list(STORAGE)}')
        if self.aerial_precision not in PRECISION:
            raise ConfigError(f'aerial_precision {self.aerial_precision!r} unknown; '
                              f'valid: {list(PRECISION)}')
        if self.phases & (self.phases - 1):
            raise ConfigError(f'phases {self.phases}: must be a power of two (1, 2, 4, 8, 16 or '
                              f'32), so a pose splits into its cell and phase by bit shifts')


class FieldTable:
    """One aerial's warp field per cell; `scores` of poses against a frame's ground columns."""

    def __init__(self, field: WarpField, image: np.ndarray,
                 cfg: FieldTableConfig = FieldTableConfig(), out: dict | None = None,
                 progress: bool = False):
        """
        Tabulate ``field`` on ``image`` (as `WarpField.frozen` takes it, at ``aerial_mpp``).

        ``out``: zero-filled ``z`` and ``norms`` of `shapes` to fill in place (e.g. memory
        maps of a file, so a map larger than memory is built a band at a time); default: new
        tensors in memory. ``progress``: a progress bar per band.
        """
        side = int(image.shape[0])
        self._build(field, image_bands(field, image, dtype=aerial_dtype(cfg.aerial_precision)),
                    side, cfg, out, progress)

    @classmethod
    def from_taps(cls, field: WarpField, taps: torch.Tensor, side: int,
                  cfg: FieldTableConfig = FieldTableConfig()) -> FieldTable:
        """Tabulate frozen taps ``(232, h, w)`` of an aerial of ``side`` px."""
        if taps.ndim != 3 or taps.shape[0] != FROZEN_CHANNELS \
                or min(taps.shape[1:]) * STRIDE < side:
            raise ShapeError(f'taps: expected ({FROZEN_CHANNELS}, h, w) with h, w >= '
                             f'side / {STRIDE} = {side / STRIDE:g}, got {tuple(taps.shape)}')
        table = cls.__new__(cls)
        h, w = taps.shape[1:]
        table._build(field, (h, w, h, lambda y: taps[:, y:]), side, cfg, None, False)
        return table

    @staticmethod
    def shapes(field_cfg: WarpFieldConfig, cfg: FieldTableConfig, side: int) -> dict:
        """``name -> (dtype, shape)`` of the stored ``z``, ``norms`` (and ``basis``)."""
        probe = FieldTable.__new__(FieldTable)
        probe._geometry(field_cfg, cfg, side, compile_scores=False)
        cells = -(-side // 16) * 2 + 2 * probe.margin            # padded to 16 px, 8 px cells
        n, d = probe.norm_side, cfg.basis_dims or field_cfg.dims
        out = {'z': (storage_dtype(cfg.storage), (cells, cells, field_cfg.directions, d)),
               'norms': (torch.float32, (n, n, cfg.norm_headings))}
        if cfg.basis_dims:
            out['basis'] = (torch.float32, (field_cfg.dims, d))
        return out

    def _build(self, field: WarpField, bands: tuple, side: int, cfg: FieldTableConfig,
               out: dict | None, progress: bool) -> None:
        fc = field.cfg
        if fc.column_mix or fc.row_affine:
            raise ModelError('field table: a field with column_mix or row_affine mixes the '
                             'sampled vectors per pose and cannot be tabulated; train it '
                             'without them')
        self._geometry(fc, cfg, side)
        m, d, (h, w) = self.margin, cfg.basis_dims or fc.dims, bands[:2]
        # stored in 16 bits (half the memory of a map), zero-padded by the rays' reach
        self.z = torch.zeros(h + 2 * m, w + 2 * m, fc.directions, d,
                             dtype=storage_dtype(cfg.storage)) if out is None else out['z']
        self.basis = tabulate(field, bands, self.z, m, cfg.basis_dims, progress,
                              aerial_dtype(cfg.aerial_precision))
        self.norms = norm_grid(self, None if out is None else out['norms'],   # (n, n, bins)
                               progress)
        self._norm_floor()

    @classmethod
    def from_arrays(cls, field_cfg: WarpFieldConfig, side: int, z: torch.Tensor,
                    norms: torch.Tensor, cfg: FieldTableConfig = FieldTableConfig(),
                    basis: torch.Tensor | None = None) -> FieldTable:
        """Rebuild a table from its stored ``z``, ``norms`` and ``basis``, no field run."""
        table = cls.__new__(cls)
        table._geometry(field_cfg, cfg, side)
        cells = -(-side // STRIDE) + 2 * table.margin
        n = table.norm_side
        dims = cfg.basis_dims or field_cfg.dims
        want_basis = (field_cfg.dims, dims) if cfg.basis_dims else None
        if z.ndim != 4 or min(z.shape[:2]) < cells \
                or tuple(z.shape[2:]) != (field_cfg.directions, dims) \
                or tuple(norms.shape) != (n, n, cfg.norm_headings) \
                or (None if basis is None else tuple(basis.shape)) != want_basis:
            raise ShapeError(f'field table arrays: expected z (>={cells}, >={cells}, '
                             f'{field_cfg.directions}, {dims}), norms '
                             f'{(n, n, cfg.norm_headings)} and basis {want_basis} for a {side} '
                             f'px aerial, got {tuple(z.shape)}, {tuple(norms.shape)} and '
                             f'{None if basis is None else tuple(basis.shape)}')
        table.basis = None if basis is None else basis.float().contiguous()
        table.z = z.to(storage_dtype(cfg.storage)).contiguous()
        table.norms = norms.float()
        table._norm_floor()
        return table

    def _geometry(self, fc: WarpFieldConfig, cfg: FieldTableConfig, side: int,
                  compile_scores: bool = True) -> None:
        """Cell size, padding margin and the ray patterns of ``fc``'s view."""
        # every table is built to be scored: compile the scoring loop with it, not in the
        # first update (about a second, once per process)
        if compile_scores:
            compile_kernel()
        self.field_cfg, self.cfg, self.side = fc, cfg, side
        self.cell_m = STRIDE * fc.aerial_mpp
        # the camera the table's rays (and a mode check's warps) are laid out for
        self.view = fc.view if cfg.camera_height_m is None else \
            dataclasses.replace(fc.view, camera_height_m=cfg.camera_height_m)
        fwd, right, bearing = band_rays(self.view, cfg.rows, fc.columns)  # a ray per column
        self.margin = math.ceil(np.hypot(fwd, right).max() / self.cell_m) + 2
        # poses of the norm grid per side, centred on the aerial's centre
        self.norm_side = int(side * fc.aerial_mpp / 2 // cfg.norm_step_m) * 2 + 1
        self._patterns(fwd, right, bearing)

    def _patterns(self, fwd, right, bearing) -> None:
        """Cell offsets ``(headings, phases, R, C)`` per axis and bins ``(headings, C)``."""
        cfg, fc = self.cfg, self.field_cfg
        h = np.arange(cfg.headings) * 2 * math.pi / cfg.headings
        s, c = np.sin(h)[:, None, None], np.cos(h)[:, None, None]
        du = (fwd * s + right * c) / self.cell_m                        # east, in cells
        dv = -(fwd * c - right * s) / self.cell_m                       # south (image rows)
        ph = (np.arange(cfg.phases) + 0.5) / cfg.phases
        self.off_x = torch.from_numpy(np.floor(ph[None, :, None, None] + du[:, None])).long()
        self.off_y = torch.from_numpy(np.floor(ph[None, :, None, None] + dv[:, None])).long()
        k = np.round((h[:, None] + bearing[0][None]) % (2 * math.pi) / (2 * math.pi)
                     * fc.directions).astype(np.int64) % fc.directions
        self.bins_k = torch.from_numpy(k)                                # (headings, C)
        # reach of each heading's patterns in cells, (headings, 4): rows up / down, columns
        # left / right of the pose's own cell, so a frame computes only the cells ahead
        self.reach = torch.stack([self.off_y.flatten(1).amin(1), self.off_y.flatten(1).amax(1),
                                  self.off_x.flatten(1).amin(1), self.off_x.flatten(1).amax(1)],
                                 1)

    def _locate(self, poses: torch.Tensor):
        """Poses ``(P, 3)`` -> `_locate_columns` of their east, north and heading columns."""
        # numpy transposes a (P, 3) array several times faster than torch
        return self._locate_columns(*torch.from_numpy(np.ascontiguousarray(poses.numpy().T)))

    def _locate_columns(self, east: torch.Tensor, north: torch.Tensor, heading: torch.Tensor):
        """
        Contiguous float32 ``(P,)`` columns -> where the table reads the poses, int32 ``(P,)``.

        Returns the padded cell row and column, the phase row and column inside the cell, the
        heading bin of the ray patterns and the flat index of the nearest grid norm (poses off
        the grid: its edge).
        """
        # Written for speed (30,000 poses per update): every step runs on contiguous
        # columns, int64 division and float remainder (each several times the cost of a
        # multiply) are replaced by shifts and floor-subtraction.
        cfg, mpp, side, ph = self.cfg, self.field_cfg.aerial_mpp, self.side, self.cfg.phases
        # position in 1/phases of a cell (exactly floor(u) * phases + phase for the
        # power-of-two phases the config allows)
        fx = ((side / 2 + east / mpp).clamp_(0, side - 1e-3) * (ph / STRIDE)).int()
        fy = ((side / 2 - north / mpp).clamp_(0, side - 1e-3) * (ph / STRIDE)).int()
        shift = ph.bit_length() - 1
        turn = heading * (1 / (2 * math.pi))
        turn -= turn.floor()                                             # [0, 1)
        hb = (turn * cfg.headings).round_().int()
        hb.masked_fill_(hb == cfg.headings, 0)
        n = self.norm_side
        i = (n // 2 - (north / cfg.norm_step_m).round_()).clamp_(0, n - 1).int()
        j = (n // 2 + (east / cfg.norm_step_m).round_()).clamp_(0, n - 1).int()
        k = (turn * cfg.norm_headings).round_().int()
        k.masked_fill_(k == cfg.norm_headings, 0)
        return ((fy >> shift) + self.margin, (fx >> shift) + self.margin, fy & (ph - 1),
                fx & (ph - 1), hb, (i * n + j) * cfg.norm_headings + k)

    def _points(self, poses: torch.Tensor):
        """Poses ``(P, 3)`` -> padded cell rows, cols, bins of their ray points, ``(P, R, C)``."""
        cy, cx, b, a, hb = self._locate(poses)[:5]      # cell, phase row / col, heading bin
        py = cy[:, None, None] + self.off_y[hb, b]
        px = cx[:, None, None] + self.off_x[hb, a]
        return py, px, self.bins_k[hb][:, None, :].expand_as(py)

    def _sums(self, poses: torch.Tensor) -> torch.Tensor:
        """Column sums of the table at ``poses: (P, 3)``: ``(P, C * D)``."""
        cy, cx, k = self._points(poses)
        return self.z[cy, cx, k].float().sum(1).flatten(1)

    def _norm_floor(self) -> None:
        """Set the least norm a pose is divided by: a tenth of the grid's median."""
        # A pose whose rays leave the aerial has a small norm, and the grid pose nearest to it
        # may see even less (none at all): its column sums over that norm would not be a
        # cosine. A floor keeps every score in [-1, 1] and such a pose's evidence small.
        # of at most a million evenly spaced grid norms: a city's grid holds hundreds of
        # millions, read through a memory map
        flat = self.norms.view(-1)
        flat = flat[::max(1, flat.numel() >> 20)]
        pos = flat[flat > 0]
        self.floor = float(pos.median()) / 10 if pos.numel() else 1e-9

    def _norm(self, poses: torch.Tensor) -> torch.Tensor:
        """Read the grid norm nearest to each pose ``(P,)``."""
        return self._norm_at(self._locate(poses)[5])

    def _norm_at(self, index: torch.Tensor) -> torch.Tensor:
        """Grid norms at `_locate`'s flat ``index`` ``(P,)``, at least the floor."""
        # one flat index_select: several times faster than indexing with three tensors
        return self.norms.view(-1).index_select(0, index).clamp_min_(self.floor)

    @staticmethod
    def _check(poses) -> torch.Tensor:
        return torch.from_numpy(check_poses(poses))

    @torch.no_grad()
    def scores(self, ground: torch.Tensor, poses) -> torch.Tensor:
        """
        Cosine score of each pose: ``ground: (C, D)`` projected columns, ``poses: (P, 3)``.

        Returns ``(P,)`` float32 in [-1, 1]; near 0 where the rays leave the aerial.
        """
        poses = check_poses(poses)
        return self._scores(ground, np.ascontiguousarray(poses.T))

    @torch.no_grad()
    def score_columns(self, ground: torch.Tensor, east, north, heading) -> torch.Tensor:
        """
        `scores` of poses given as three ``(P,)`` columns (east_m, north_m, heading_rad).

        Saves the filter building and transposing a ``(P, 3)`` array every update.
        """
        cols = np.empty((3, len(east)), np.float32)
        for row, v in zip(cols, (east, north, heading)):
            if np.shape(v) != (len(east),):
                raise ShapeError(f'score_columns: expected three (P,) columns, got shapes '
                                 f'{[np.shape(c) for c in (east, north, heading)]}')
            row[:] = v
        if not np.isfinite(cols).all():
            raise ShapeError('score_columns: poses must be finite')
        return self._scores(ground, cols)

    def _scores(self, ground: torch.Tensor, cols: np.ndarray) -> torch.Tensor:
        """`scores` of ``cols: (3, P)`` float32, contiguous."""
        fc = self.field_cfg
        ncol, dims, bins = fc.columns, fc.dims, fc.directions
        ground = torch.as_tensor(ground, dtype=torch.float32)
        if ground.shape != (ncol, dims):
            raise ShapeError(f'ground: expected ({ncol}, {dims}) columns, got '
                             f'{tuple(ground.shape)}')
        if self.basis is not None:        # the frame on the table's basis, as its cells
            ground = ground @ self.basis
            dims = ground.shape[1]
        if cols.shape[1] == 0:
            return torch.zeros(0)
        located = self._locate_columns(*torch.from_numpy(cols))
        cy, cx, b, a, hb, norm_index = located
        # only the direction bins the poses' rays read (with a compass, 2-3 of 8), and only
        # the window of cells they reach (with a compass, little behind the poses)
        hb_used = torch.bincount(hb, minlength=self.cfg.headings).nonzero()[:, 0]
        up, down, left, right = self.reach[hb_used].T
        y0, y1 = int(cy.min()) + int(up.min()), int(cy.max()) + int(down.max()) + 1
        x0, x1 = int(cx.min()) + int(left.min()), int(cx.max()) + int(right.max()) + 1
        if y0 < 0 or x0 < 0 or y1 > self.z.shape[0] or x1 > self.z.shape[1]:
            # the padding margin rules this out; the compiled loop must never read outside
            raise ModelError(f'field table: window rows {y0}:{y1}, columns {x0}:{x1} leave '
                             f'the padded table {tuple(self.z.shape[:2])}')
        used = torch.zeros(bins, dtype=torch.bool)
        used[self.bins_k[hb_used].flatten()] = True
        bins_used = used.nonzero()[:, 0]
        slot = torch.cumsum(used.long(), 0) - 1                          # bin -> its slot
        nb = len(bins_used)
        if prefer_points((y1 - y0) * (x1 - x0), nb, ncol, len(cy), self.off_y.shape[2] * ncol):
            # a cloud spread over much of a large map: gather per pose, not per window cell
            return point_scores(self, ground, located, self._norm_at(norm_index),
                                float(ground.norm()))
        # per-bin slices stacked: faster than index_select over the third dimension
        win = torch.stack([self.z[y0:y1, x0:x1, k] for k in bins_used.tolist()], 2)
        # win: (h', w', K', D)
        if win.dtype == torch.bfloat16:
            frame = (win.reshape(-1, dims) @ ground.T.bfloat16()).view(-1)  # (h' w' K' C,)
        else:
            frame = (win.float().reshape(-1, dims) @ ground.T).view(-1)
        row, cell = (x1 - x0) * nb * ncol, nb * ncol
        col = torch.arange(ncol)
        # flat offsets of every pattern: (headings, phases, phases, R, C)
        pattern = (self.off_y[:, :, None] * row + self.off_x[:, None] * cell
                   + (slot[self.bins_k] * ncol + col)[:, None, None, None]).flatten(3)
        if frame.numel() >= 2 ** 31:
            raise ModelError(f'field table: a window of {frame.numel()} scalars does not fit '
                             f'int32 offsets; score the poses in smaller groups')
        base = ((cy - y0) * row + (cx - x0) * cell).numpy()              # (P,) int32
        key = ((hb * self.cfg.phases + b) * self.cfg.phases + a).numpy()
        pattern = pattern.view(-1, pattern.shape[-1]).to(torch.int32).numpy()  # (K, R * C)
        norm = self._norm_at(norm_index).numpy()
        return torch.from_numpy(gather_scores(base, key, pattern, frame.float().numpy(), norm,
                                              float(ground.norm())))

    @torch.no_grad()
    def descriptors(self, poses) -> np.ndarray:
        """
        ``(P, C * D)`` column sums over the grid norm, for descriptor-based evaluation.

        Their dot product with an L2-normalised ground descriptor is `scores`.
        """
        poses = self._check(poses)
        return (self._sums(poses) / self._norm(poses)[:, None]).numpy()
