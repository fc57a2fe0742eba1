"""
Distil the view-warp matcher into a warp field, from aerial imagery alone.

Samples: random camera poses over each training aerial (and its 8 rotations / mirror images,
and a few appearance versions of each: `aerial_versions`); the target of a pose is the
teacher's column features of the aerial (that version, or the clean one) warped to it
(`view_warp.aerial_view` + the frozen Lite0 band-pooled stage 5, `WarpField.teacher_columns`).
The field space is the top ``dims`` singular vectors of the teacher columns (uncentred by
default: the teacher compares raw features; ``centred_projection`` fits them minus their
mean). Loss per batch of poses on one image: a symmetric InfoNCE between predicted and target
descriptors (the other poses of the batch, on the same aerial, are the negatives) plus
``cosine_weight`` x (1 - cosine).

Validation: ``val_fraction`` of the poses are held out of training, but they lie on the
training images, so their number measures how well the field has learnt those places.
Validation imagery (``run(..., val_images=...)``) is a held-out *area*: its teacher poses are
never trained on, so its number says how the field describes a place it has not seen. Both give
the mean cosine to the teacher and R@1 among pools of ``val_pool`` poses of one image version.

Outputs (`WarpFieldTrainer.run`): the weights (safetensors, config in the metadata, see
`save_field`), ``<out>.yaml`` (resolved configs), ``<out>.curve.png``, ``<out>.log.json`` and
``<out>.versions.png`` (the first aerial as the teacher sees it and in each version).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from rewag_ros.base.config import check_ranges, dump_config, param, to_dict
from rewag_ros.base.errors import DataError, check_registry
from rewag_ros.model.view_warp import aerial_view
from rewag_ros.model.warp_field import (
    FIELD_VARIANTS,
    WarpField,
    WarpFieldConfig,
    save_field,
)
from rewag_ros.train.aerial_versions import (
    AerialVersions,
    aerial_version,
    dihedral,
    teacher_view,
    versions_sheet,
)


@dataclass(frozen=True)
class DistillConfig:
    """Samples and optimisation of the distillation."""

    # before `field`: from that line on the class body's `field` is this attribute
    versions: AerialVersions = field(default_factory=AerialVersions)
    field: WarpFieldConfig = field(default_factory=WarpFieldConfig)
    samples: int = param(28000, 'teacher poses in all', (64, 10_000_000))
    margin_m: float = param(20.0, 'camera positions stay this far inside each aerial (m)',
                            (0.0, 1000.0))
    val_fraction: float = param(0.08, 'poses held out for the validation number', (0.0, 0.5))
    val_samples: int = param(1200, 'teacher poses drawn on the validation imagery (a '
                             'held-out area), when there is any', (2, 1_000_000))
    val_pool: int = param(24, 'poses of one image version per R@1 pool of the validation '
                          '(held-out poses and held-out area alike)', (2, 4096))
    weight_decay: float = param(1e-4, 'AdamW weight decay', (0.0, 10.0))
    centred_projection: bool = param(False, 'fit the field space on the teacher columns minus '
                                     'their mean, so the direction every view shares does not '
                                     'take one of the dims; false: uncentred')
    epochs: int = param(10, 'passes over the training poses', (1, 1000))
    batch: int = param(64, 'poses per step (all on one aerial version)', (2, 4096))
    lr: float = param(2e-3, 'peak learning rate (one-cycle)', (1e-6, 1.0))
    temperature: float = param(0.07, 'InfoNCE temperature', (1e-3, 10.0))
    cosine_weight: float = param(5.0, 'weight of 1 - cosine(pred, target)', (0.0, 100.0))
    seed: int = param(0, 'seed of the poses, the split and the initialisation')
    variant: str = param('rewag', "what the field reads: 'rewag', each pose; 'heading_only' "
                         "(the ablation), the centre of the pose's tile at the pose's heading, "
                         'for a camera anywhere in the tile')
    tile_size_m: float = param(60.0, "heading_only: side of the tiles whose centres the field "
                               "reads (m; tile edges every tile_size_m from each aerial's "
                               'centre)', (1.0, 1000.0))

    def __post_init__(self):
        check_ranges(self)
        check_registry(dict.fromkeys(FIELD_VARIANTS), self.variant, 'field variant')


def teacher_samples(model: WarpField, images: list[np.ndarray], cfg: DistillConfig,
                    progress: bool = True, samples: int | None = None,
                    stream: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """
    Draw ``samples`` (default ``cfg.samples``) poses over the image versions.

    ``stream`` > 0 draws an independent set from the same seed (the validation imagery's).
    Returns ``(recs, targets)``.

    ``images``: ``(S, S)`` gray or ``(S, S, 3)`` RGB (``cfg.field.color``) uint8 aerials at
    ``cfg.field.aerial_mpp``. ``recs: (N, 5)``:
    version index, east_m, north_m, heading_rad, 0; ``targets: (N, 112, columns)`` float16.
    """
    mpp = cfg.field.aerial_mpp
    versions = [(i, d, p) for i in range(len(images)) for d in range(8)
                for p in range(cfg.versions.count)]
    half = [(images[i].shape[0] * mpp) / 2 - cfg.margin_m for i, _, _ in versions]
    if min(half) <= 0:
        raise DataError(f'an aerial is smaller than twice the margin ({cfg.margin_m} m) at '
                        f'{mpp} m/px; give larger images or a smaller margin_m')
    samples = cfg.samples if samples is None else samples
    rng = np.random.default_rng([cfg.seed, stream] if stream else cfg.seed)
    which = rng.integers(len(versions), size=samples)
    recs = np.zeros((samples, 5), np.float64)
    targets = np.zeros((samples, 112, cfg.field.columns), np.float16)
    cache: dict[int, np.ndarray] = {}
    order = np.argsort(which, kind='stable')         # one version at a time
    batch: list[int] = []
    views: list[np.ndarray] = []
    for n in tqdm(order, desc='teacher poses', disable=not progress, mininterval=10):
        v = int(which[n])
        if v not in cache:
            cache.clear()
            i, d, p = versions[v]
            g = teacher_view(dihedral(images[i])[d], (cfg.seed, i, d), p, cfg.versions)
            cache[v] = g if g.ndim == 3 else np.repeat(g[..., None], 3, axis=2)
        e, nn_ = rng.uniform(-half[v], half[v], 2)
        h = rng.uniform(0.0, 2 * math.pi)
        recs[n] = (v, e, nn_, h, 0)
        views.append(aerial_view(cache[v], mpp, cfg.field.view, e, nn_, h))
        batch.append(n)
        if len(batch) == 32:
            targets[batch] = model.teacher_columns(np.stack(views)).numpy()
            batch, views = [], []
    if batch:
        targets[batch] = model.teacher_columns(np.stack(views)).numpy()
    return recs, targets


def fit_projection(targets: np.ndarray, dims: int, centred: bool = False) -> torch.Tensor:
    """
    Top ``dims`` right singular vectors of the teacher columns: ``(112, dims)``.

    ``targets: (N, 112, columns)``; ``centred``: of the columns minus their mean.
    """
    cols = targets.astype(np.float32).transpose(0, 2, 1).reshape(-1, targets.shape[1])
    step = max(1, len(cols) // 200_000)
    cols = cols[::step]
    if centred:
        cols = cols - cols.mean(0)
    _, _, vt = np.linalg.svd(cols, full_matrices=False)
    return torch.from_numpy(np.ascontiguousarray(vt[:dims].T))


def distill_loss(pred: torch.Tensor, target: torch.Tensor, cfg: DistillConfig) -> torch.Tensor:
    """``pred, target: (B, columns, dims)`` -> symmetric InfoNCE + weighted (1 - cosine)."""
    p = F.normalize(pred.flatten(1), dim=1)
    t = F.normalize(target.flatten(1), dim=1)
    logits = p @ t.T / cfg.temperature
    labels = torch.arange(len(p))
    return (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels)
            + cfg.cosine_weight * (1 - (p * t).sum(1)).mean())


class WarpFieldTrainer:
    """Teacher samples once, then ``cfg.epochs`` of distillation; `run` writes the outputs."""

    def __init__(self, cfg: DistillConfig, backbone: torch.nn.Module, progress: bool = True):
        self.cfg, self.progress = cfg, progress
        torch.manual_seed(cfg.seed)
        self.model = WarpField(cfg.field, backbone)
        self.model.variant = cfg.variant

    def run(self, images: list[np.ndarray], out: str | Path,
            teacher_cache: str | Path | None = None,
            val_images: list[np.ndarray] | None = None) -> dict:
        """
        Train on ``images`` (as `teacher_samples` takes them); write ``out`` + sidecars.

        ``teacher_cache``: an ``.npz`` of the teacher samples, reused when it was written for
        the same images, poses and view (else recomputed and rewritten), so runs that differ
        only in the head or the optimisation share the slow part; the validation imagery's
        samples go to ``<stem>.val.npz`` next to it. ``val_images``: a held-out area, never
        trained on (module docstring); adds ``area_r1`` and ``area_cosine`` to every epoch.
        """
        cfg, model = self.cfg, self.model
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        recs, targets = self._samples(images, teacher_cache)
        model.projection.copy_(fit_projection(targets, cfg.field.dims,
                                              cfg.centred_projection))
        tgt = model.project(torch.from_numpy(targets.astype(np.float32)))   # (N, cols, D)
        area = None
        if val_images:
            vcache = None if teacher_cache is None else \
                Path(teacher_cache).with_suffix('.val.npz')
            vrecs, vtargets = self._samples(val_images, vcache, cfg.val_samples, stream=2)
            area = (self._taps(val_images), vrecs,
                    model.project(torch.from_numpy(vtargets.astype(np.float32))))
        rng = np.random.default_rng([cfg.seed, 1])
        val = rng.random(len(recs)) < cfg.val_fraction
        versions = recs[:, 0].astype(int)
        taps = self._taps(images)
        trained = [p for p in model.parameters() if p.requires_grad]     # not the backbone
        opt = torch.optim.AdamW(trained, cfg.lr, weight_decay=cfg.weight_decay)
        groups = [np.flatnonzero((versions == v) & ~val) for v in np.unique(versions)]
        steps = sum(len(self._chunks(g)) for g in groups)
        if steps == 0:
            raise DataError(f'{len(recs)} poses give no batch of two poses on one aerial '
                            f'version; raise samples')
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.epochs * steps)
        log = []
        for epoch in range(cfg.epochs):
            model.train()
            batches = [c for g in groups for c in self._chunks(rng.permutation(g))]
            total = 0.0
            for b in tqdm([batches[i] for i in rng.permutation(len(batches))],
                          desc=f'epoch {epoch + 1}/{cfg.epochs}', disable=not self.progress,
                          mininterval=10):
                loss = distill_loss(self._predict(taps, recs[b]), tgt[b], cfg)
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                total += loss.item()
            log.append({'epoch': epoch + 1, 'loss': total / len(batches),
                        **self._validate(taps, recs, tgt, np.flatnonzero(val))})
            if area is not None:
                log[-1].update(self._validate_area(*area))
            tqdm.write(json.dumps(log[-1]))
        model.eval()
        save_field(model, out, {'epochs': cfg.epochs, 'samples': cfg.samples})
        dump_config(cfg, out.with_suffix('.yaml'))
        out.with_suffix('.log.json').write_text(json.dumps(log, indent=2))
        _curve(log, out.with_suffix('.curve.png'))
        versions_sheet(images[0], cfg.versions, cfg.seed, out.with_suffix('.versions.png'))
        return log[-1]

    def _samples(self, images, cache, samples: int | None = None,
                 stream: int = 0) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.cfg
        samples = cfg.samples if samples is None else samples
        h = hashlib.sha256(json.dumps([to_dict(cfg.field.view), cfg.field.aerial_mpp,
                                       cfg.field.columns, samples, cfg.margin_m,
                                       cfg.seed] + ([stream] if stream else [])
                                      # the default versions keep the key they always had,
                                      # so existing teacher caches stay valid
                                      + ([to_dict(cfg.versions)]
                                         if cfg.versions != AerialVersions() else [])).encode())
        for img in images:
            h.update(np.ascontiguousarray(img).tobytes())
        key = np.frombuffer(h.digest(), np.uint8)
        if cache is not None and Path(cache).is_file():
            with np.load(cache, allow_pickle=False) as z:
                if np.array_equal(z['key'], key):
                    return z['recs'], z['targets']
            tqdm.write(f'{cache}: written for other images or poses; recomputing it')
        recs, targets = teacher_samples(self.model, images, cfg, self.progress, samples, stream)
        if cache is not None:
            tmp = Path(cache).with_name(Path(cache).name + '.partial.npz')
            np.savez(tmp, key=key, recs=recs, targets=targets)
            tmp.replace(cache)
        return recs, targets

    def _chunks(self, idx: np.ndarray) -> list[np.ndarray]:
        """Batches of ``cfg.batch`` (the last may be smaller, never a single pose)."""
        b = self.cfg.batch
        return [idx[s:s + b] for s in range(0, len(idx), b) if len(idx[s:s + b]) >= 2]

    def _taps(self, images):
        taps, vc = {}, self.cfg.versions
        for i, img in enumerate(tqdm(images, desc='aerial features', disable=not self.progress)):
            for d, g in enumerate(dihedral(img)):
                for p in range(vc.count):
                    seen = aerial_version(g, (self.cfg.seed, i, d), p, vc)
                    taps[(i * 8 + d) * vc.count + p] = (self.model.frozen(seen), img.shape[0])
        return taps

    def _predict(self, taps, recs: np.ndarray) -> torch.Tensor:
        (t, padded), side = taps[int(recs[0, 0])]
        r = torch.from_numpy(recs).float()
        east, north = r[:, 1], r[:, 2]
        if self.cfg.variant == 'heading_only':      # the centre of the pose's tile
            size = self.cfg.tile_size_m
            east, north = ((torch.floor(v / size) + 0.5) * size for v in (east, north))
        return self.model.columns(self.model.encode(t), padded, side, east, north, r[:, 3])

    def _validate(self, taps, recs, tgt, idx) -> dict:
        """Mean cosine and in-image R@1 of the held-out poses on the training images."""
        r = self._pooled(taps, recs[idx], tgt[idx])
        return {'val_cosine': r[0], 'val_r1_in_image': r[1], 'val_poses': r[2]}

    def _validate_area(self, taps, recs, tgt) -> dict:
        """Mean cosine and R@1 of the poses on the held-out area (validation imagery)."""
        r = self._pooled(taps, recs, tgt)
        return {'area_cosine': r[0], 'area_r1': r[1], 'area_poses': r[2]}

    @torch.no_grad()
    def _pooled(self, taps, recs, tgt) -> tuple[float, float, int]:
        """Cosine to the teacher, and R@1 in pools of ``val_pool`` poses of one version."""
        self.model.eval()
        cos, hit = [], []
        for v in np.unique(recs[:, 0]):
            idx = np.flatnonzero(recs[:, 0] == v)
            for s in range(0, len(idx), self.cfg.val_pool):
                sel = idx[s:s + self.cfg.val_pool]
                if len(sel) < 2:
                    continue
                p = F.normalize(self._predict(taps, recs[sel]).flatten(1), dim=1)
                t = F.normalize(tgt[sel].flatten(1), dim=1)
                sim = p @ t.T
                cos += sim.diag().tolist()
                hit += (sim.argmax(0) == torch.arange(len(sel))).tolist()
        return (float(np.mean(cos)) if cos else float('nan'),
                float(np.mean(hit)) if hit else float('nan'), len(cos))


def _curve(log: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ep = [r['epoch'] for r in log]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(ep, [r['loss'] for r in log], 'o-')
    ax[0].set(xlabel='epoch', ylabel='training loss')
    ax[1].plot(ep, [r['val_r1_in_image'] for r in log], 'o-', label='R@1 within the image')
    ax[1].plot(ep, [r['val_cosine'] for r in log], 's-', label='cosine to the teacher')
    if 'area_r1' in log[0]:
        ax[1].plot(ep, [r['area_r1'] for r in log], 'o--', label='R@1, held-out area')
        ax[1].plot(ep, [r['area_cosine'] for r in log], 's--', label='cosine, held-out area')
    ax[1].set(xlabel='epoch', ylim=(0, 1))
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
