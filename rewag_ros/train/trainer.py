"""
Two-stage training (`rewag train`): soft-margin triplet, then trinomial; DDP-ready.

Run directory layout (``--out RUN``)::

    RUN/config.yaml                resolved `TrainConfig` (model config included)
    RUN/checkpoint/model.safetensors, optim.safetensors, state.json   (every epoch; --resume)
    RUN/model.safetensors (+ .yaml) final weights
    RUN/metrics.json               per-epoch history (loss, R@1, R@5, R@1%, hit rate, pose_acc)
    RUN/training_curve.png

Under ``torchrun --nproc_per_node=N`` every rank trains on its own shard of each epoch's
permutation inside `DistributedDataParallel` (gloo on CPU, nccl on GPU); rank 0 validates and
writes the files. Randomness is derived from (seed, epoch, rank), so a resumed run draws the
same batches as an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import load_file, save_file
from torch import nn
from tqdm import tqdm

from rewag_ros.base.config import (
    dump_config,
    from_dict,
    load_config,
    merge,
    param,
    to_dict,
)
from rewag_ros.base.errors import ConfigError, DataError
from rewag_ros.model.config import ModelConfig
from rewag_ros.model.siamese import RewagModel
from rewag_ros.model.weights import (
    build_model,
    load_state,
    read_weights,
    save_model,
)
from rewag_ros.train.augment import RandomizationConfig
from rewag_ros.train.dataset import PairBatch, VigorPairs
from rewag_ros.train.evaluation import retrieval
from rewag_ros.train.loss import (
    LossConfig,
    pose_ranking,
    soft_margin_triplet,
    trinomial,
)


@dataclass(frozen=True)
class TrainConfig:
    """Resolved training configuration (``model`` and ``loss`` are nested sections)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train_split: str = 'same_area_balanced_train.txt'
    val_split: str = 'same_area_balanced_test.txt'
    cities: tuple[str, ...] = ()
    pano_width: int = 512
    max_train_pairs: int = 0
    max_val_pairs: int = 400
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    epochs_triplet: int = 30
    epochs_trinomial: int = 15
    steps_per_epoch: int = 0          # 0 = one pass over the (sharded) training split
    augment: bool = True
    seed: int = 0
    threads: int = 0                  # torch intra-op threads per process (0 = default)
    device: str = 'auto'              # auto | cpu | cuda
    init_weights: str = ''            # fine-tune: start from this weights file ('' = scratch)
    freeze_backbone: bool = param(False, 'keep the (pretrained) backbones frozen: their '
                                  'features are computed once and only the heads train')
    feature_headings: int = param(4, 'freeze_backbone: crops per panorama (evenly spaced '
                                  'bearings)', (1, 64))
    trainable_blocks: int = param(0, 'freeze_backbone: last backbone blocks still trained '
                                  '(efficientnet_lite0: its stage-5 blocks, 0-3); features are '
                                  'cached before them', (0, 3))
    freeze_ground_backbone: bool = param(False, 'keep the ground branch\'s (pretrained) '
                                         'backbone frozen while everything else trains')
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)

    def __post_init__(self):
        if self.batch_size < 2:
            raise ConfigError('batch_size must be >= 2 (the batch provides the negatives)')
        if self.epochs_triplet < 0 or self.epochs_trinomial < 0:
            raise ConfigError('epochs must be >= 0')
        if self.device not in ('auto', 'cpu', 'cuda'):
            raise ConfigError(f'device must be auto, cpu or cuda, got {self.device!r}')


class TrainStep(nn.Module):
    """Wraps the model so that one ``forward`` computes every embedding of a batch (DDP)."""

    def __init__(self, model: RewagModel):
        super().__init__()
        self.model = model

    def forward(self, ground, sats, pose_pos, pose_wrong, pose_semi=None):
        """Embeddings of the batch: ground (true, wrong[, semi] pose) and tiles."""
        base = self.model.ground_base(ground)
        g_pos = self.model.ground_head_reference(base, pose_pos)
        g_wrong = self.model.ground_head_reference(base, pose_wrong)
        g_semi = None if pose_semi is None else self.model.ground_head_reference(base, pose_semi)
        return g_pos, g_wrong, g_semi, self.model.embed_satellite(sats)


def batch_loss(step: nn.Module, b: PairBatch, stage: str, cfg: LossConfig,
               device: torch.device) -> tuple[torch.Tensor, dict]:
    """Loss of one batch for ``stage`` in {'triplet', 'trinomial'} (see `loss` docstring)."""
    B = b.ground.shape[0]
    to = (lambda x: x.to(device, non_blocking=True))
    containing = b.containing.to(device)
    if stage == 'triplet':
        g_pos, g_wrong, _, sat = step(to(b.ground), to(b.sat_pos), to(b.pose_pos),
                                      to(b.pose_wrong))
        tiles = b.tile_pos.to(device)
        neg_mask = ~(containing[:, :, None] == tiles[None, None, :]).any(1)   # (B, B)
        sim = g_pos @ sat.T
        l_main = soft_margin_triplet(sim, neg_mask, cfg.alpha)
        sim_pos = sim.diagonal()
    else:
        sats = torch.cat([b.sat_pos, b.sat_semi])
        g_pos, g_wrong, g_semi, sat = step(to(b.ground), to(sats), to(b.pose_pos),
                                           to(b.pose_wrong), to(b.pose_semi))
        tiles = torch.cat([b.tile_pos, b.tile_semi]).to(device)
        neg_mask = ~(containing[:, :, None] == tiles[None, None, :]).any(1)   # (B, 2B)
        sim = g_pos @ sat.T
        sim_pos = sim.diagonal()
        sim_semi = (g_semi * sat[B:]).sum(1, keepdim=True)
        l_main = trinomial(sim_pos, sim_semi, sim, neg_mask, cfg)
    sim_wrong = (g_wrong * sat[:B]).sum(1)
    l_pose = pose_ranking(sim_pos, sim_wrong, cfg.alpha)
    loss = l_main + cfg.pose_weight * l_pose
    return loss, {'loss': float(loss.detach()), 'main': float(l_main.detach()),
                  'pose': float(l_pose.detach())}


def config_diff(mcfg: ModelConfig, fcfg: ModelConfig, ignore: tuple[str, ...] = ()) -> str:
    """``'field: file X vs run Y, ...'`` for the fields where ``fcfg`` differs ('' if none)."""
    mine, theirs = to_dict(mcfg), to_dict(fcfg)
    return ', '.join(f'{k}: file {theirs.get(k)!r} vs run {mine[k]!r}' for k in sorted(mine)
                     if k not in ignore and mine[k] != theirs.get(k))


def init_from(model: RewagModel, mcfg: ModelConfig, path: str | Path) -> None:
    """
    Load the weights of ``path`` into ``model`` to fine-tune them (``init_weights``).

    The file's model config must equal ``mcfg`` field by field, else `ConfigError` names the
    fields. Two may differ: ``pretrained`` only says where a from-scratch backbone starts, and
    ``head`` (the SAFA activation) has the same parameters either way, so a ReLU model can be
    fine-tuned into a linear one.
    """
    fcfg, state, _ = read_weights(path)
    diff = config_diff(mcfg, fcfg, ignore=('pretrained', 'head'))
    if diff:
        raise ConfigError(f'init_weights {path} has a different model config: {diff}')
    load_state(model, state, str(path))


def _dist_info() -> tuple[int, int, int]:
    world = int(os.environ.get('WORLD_SIZE', '1'))
    return int(os.environ.get('RANK', '0')), world, int(os.environ.get('LOCAL_RANK', '0'))


def _lr_at(cfg: TrainConfig, epoch: int) -> float:
    total = max(1, cfg.epochs_triplet + cfg.epochs_trinomial)
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * epoch / total))


def end_epoch(cfg: TrainConfig, epoch: int, stage: str, logs: list[dict], metrics: dict,
              t0: float, history: list[dict], model, opt, ckpt: Path, show: bool) -> None:
    """Record the epoch in ``history``, print it, checkpoint model + optimizer + state."""
    history.append({'epoch': epoch, 'stage': stage, 'lr': _lr_at(cfg, epoch),
                    'train_loss': float(np.mean([x['loss'] for x in logs])),
                    'train_pose_loss': float(np.mean([x['pose'] for x in logs])),
                    'seconds': time.perf_counter() - t0, 'val': metrics})
    if show:
        extra = ''.join(f' {label} {metrics[k]:.3f}'
                        for k, label in (('r@1%', 'R@1%'), ('hit_rate', 'hit')) if k in metrics)
        tqdm.write(f'epoch {epoch + 1}: loss {history[-1]["train_loss"]:.4f} '
                   f'R@1 {metrics["r@1"]:.3f} R@5 {metrics["r@5"]:.3f}{extra} '
                   f'pose_acc {metrics["pose_acc"]:.3f}')
    save_model(model, ckpt / 'model.safetensors')
    _save_optimizer(opt, ckpt / 'optim.safetensors')
    (ckpt / 'state.json').write_text(json.dumps({'epoch': epoch, 'history': history}))


def _save_optimizer(opt: torch.optim.Optimizer, path: Path) -> None:
    flat = {}
    for i, st in opt.state_dict()['state'].items():
        for k, v in st.items():
            flat[f'{i}.{k}'] = torch.as_tensor(v).detach().cpu().contiguous().float() \
                if k == 'step' else v.detach().cpu().contiguous()
    save_file(flat, str(path))


def _load_optimizer(opt: torch.optim.Optimizer, path: Path) -> None:
    flat = load_file(str(path))
    sd = opt.state_dict()
    state: dict[int, dict] = {}
    for key, v in flat.items():
        i, k = key.split('.', 1)
        state.setdefault(int(i), {})[k] = v
    sd['state'] = state
    opt.load_state_dict(sd)


def plot_curve(history: list[dict], path: Path) -> Path:
    """Training curve PNG: loss and validation recalls per epoch."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ep = [h['epoch'] + 1 for h in history]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(ep, [h['train_loss'] for h in history], 'k.-', label='train loss')
    a1.plot(ep, [h['train_pose_loss'] for h in history], 'b.--', label='pose term')
    a1.set_xlabel('epoch')
    a1.set_ylabel('loss')
    a1.legend()
    for key, st in (('r@1', 'r.-'), ('r@5', 'g.-'), ('r@1%', 'b.-'), ('hit_rate', 'm.--'),
                    ('pose_acc', 'c.--')):
        a2.plot(ep, [h['val'][key] for h in history], st, label=key)
    n1 = sum(h['stage'] == 'triplet' for h in history)
    for ax in (a1, a2):
        if 0 < n1 < len(history):
            ax.axvline(n1 + 0.5, color='grey', lw=0.8)
    a2.set_xlabel('epoch')
    a2.set_ylim(0, 1)
    a2.legend()
    a2.set_title('validation (stage 1 triplet | stage 2 trinomial)')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(cfg: TrainConfig, data: str | Path | list, out: str | Path, resume: bool = False,
         progress: bool = True, stop_after_epochs: int | None = None,
         cache_dir: str | Path | None = None) -> Path:
    """
    Train per ``cfg`` on the VIGOR-layout ``data`` into run dir ``out``; return weights path.

    ``cache_dir`` shares the decoded images between concurrent runs (`array_cache`); it changes
    memory use only, never the result.

    ``stop_after_epochs`` ends the run early (as if interrupted) after that many epochs in
    total; ``resume=True`` continues from ``out/checkpoint``.
    """
    if cfg.freeze_backbone:
        if cfg.model.sat_backbone:
            raise ConfigError(f'freeze_backbone keeps both backbones frozen, but sat_backbone '
                              f'{cfg.model.sat_backbone!r} starts from scratch; use '
                              f'freeze_ground_backbone instead')
        from rewag_ros.train import head_trainer
        return head_trainer.main(cfg, data, out, resume, progress, stop_after_epochs, cache_dir)
    rank, world, local = _dist_info()
    use_cuda = cfg.device == 'cuda' or (cfg.device == 'auto' and torch.cuda.is_available())
    if world > 1 and not dist.is_initialized():
        dist.init_process_group('nccl' if use_cuda else 'gloo')
    device = torch.device(f'cuda:{local}' if use_cuda else 'cpu')
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(out)
    ckpt = out / 'checkpoint'
    show = progress and rank == 0
    train = VigorPairs(data, cfg.train_split, cfg.model, cfg.cities, cfg.pano_width,
                       cfg.max_train_pairs, progress=show, cache_dir=cache_dir)
    try:
        val = VigorPairs(data, cfg.val_split, cfg.model, cfg.cities, cfg.pano_width,
                         cfg.max_val_pairs, progress=show, all_tiles=True, cache_dir=cache_dir)
    except DataError:
        val = train                      # no validation split: validate on (part of) train
    resuming = resume and (ckpt / 'state.json').is_file()
    model = build_model(cfg.model, seed=cfg.seed).to(device)
    if cfg.init_weights and not resuming:
        init_from(model, cfg.model, cfg.init_weights)
    if cfg.freeze_ground_backbone:
        model.ground_backbone.requires_grad_(False)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    history: list[dict] = []
    start = 0
    if resuming:
        mcfg, state, _ = read_weights(ckpt / 'model.safetensors')
        diff = config_diff(cfg.model, mcfg)
        if diff:
            raise ConfigError(f'--resume: {ckpt} was trained with a different model config: '
                              f'{diff}; resume with the same model settings or start a new run')
        load_state(model, state, str(ckpt))
        _load_optimizer(opt, ckpt / 'optim.safetensors')
        st = json.loads((ckpt / 'state.json').read_text())
        start, history = st['epoch'] + 1, st['history']
    step_mod: nn.Module = TrainStep(model)
    if world > 1:
        step_mod = nn.parallel.DistributedDataParallel(
            step_mod, device_ids=[local] if use_cuda else None)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        ckpt.mkdir(exist_ok=True)
        dump_config(cfg, out / 'config.yaml')
    n_local = len(train) // world
    steps = n_local // cfg.batch_size
    if cfg.steps_per_epoch:
        steps = min(steps, cfg.steps_per_epoch) if steps else cfg.steps_per_epoch
    if steps < 1:
        raise DataError(f'{len(train)} training pairs are too few for batch size '
                        f'{cfg.batch_size} on {world} process(es)')
    total = cfg.epochs_triplet + cfg.epochs_trinomial
    end = total if stop_after_epochs is None else min(total, stop_after_epochs)
    for epoch in range(start, end):
        stage = 'triplet' if epoch < cfg.epochs_triplet else 'trinomial'
        for g in opt.param_groups:
            g['lr'] = _lr_at(cfg, epoch)
        rng = np.random.default_rng([cfg.seed, epoch])
        perm = rng.permutation(len(train))[rank::world]
        brng = np.random.default_rng([cfg.seed, epoch, rank, 1])
        model.train()
        if cfg.freeze_ground_backbone:
            model.ground_backbone.eval()          # frozen: its batch statistics too
        t0 = time.perf_counter()
        logs = []
        bar = tqdm(range(steps), desc=f'epoch {epoch + 1}/{total} {stage}', disable=not show,
                   mininterval=2)
        for s in bar:
            idx = perm[(s * cfg.batch_size) % len(perm):][:cfg.batch_size]
            if len(idx) < cfg.batch_size:
                idx = np.concatenate([idx, perm[:cfg.batch_size - len(idx)]])
            b = train.batch(idx, brng, augment=cfg.augment)
            loss, log = batch_loss(step_mod, b, stage, cfg.loss, device)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            logs.append(log)
            bar.set_postfix(loss=f'{log["loss"]:.3f}', pose=f'{log["pose"]:.3f}')
        if rank == 0:
            metrics, _ = retrieval(model, val, seed=cfg.seed + 12345,
                                   max_queries=cfg.max_val_pairs)
            end_epoch(cfg, epoch, stage, logs, metrics, t0, history, model, opt, ckpt, show)
        if world > 1:
            dist.barrier()
    weights = out / 'model.safetensors'
    if end < total:                  # stopped early: only the checkpoint exists
        weights = ckpt / 'model.safetensors'
    elif rank == 0:
        save_model(model.cpu(), weights, extra={'train_config': json.dumps(to_dict(cfg))})
        (out / 'metrics.json').write_text(json.dumps({'history': history,
                                                      'final': history[-1] if history else None,
                                                      'world_size': world}, indent=2))
        if history:
            plot_curve(history, out / 'training_curve.png')
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return weights


def load_train_config(path: str | Path | None, overrides: dict | None = None) -> TrainConfig:
    """`TrainConfig` from YAML (or defaults) with a dict of top-level overrides applied."""
    cfg = load_config(TrainConfig, path)
    return from_dict(TrainConfig, merge(to_dict(cfg), overrides)) if overrides else cfg
