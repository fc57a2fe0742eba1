"""
Frozen-backbone training (``freeze_backbone: true``): backbone features once, then the heads.

With a pretrained backbone kept frozen, its features of the training images never change, so
they are computed once (`features`) and every epoch trains only the light parts
(``*_reduce`` 1x1 convs and both SAFA heads) on them: minutes instead of hours on a CPU.

Ground: every training panorama gives ``feature_headings`` crops at evenly spaced compass
bearings (random phase), each rendered with a random HFOV from ``randomization.hfov_deg`` (then
treated as the model's HFOV), tilted by a random pitch/roll and photometrically randomized
(`rewag_ros.train.augment`); its pose heading is the crop's bearing. Satellite: every tile
randomized once. Everything is seeded per image by ``(seed, index)``. The features
``(N, C, h, w)`` are float16, in ``cache_dir`` when given (shared by the three variants).

With ``trainable_blocks: k`` (EfficientNet-Lite0 only) the features are cached before the
backbone's last k blocks (k <= 3: inside stage 5, still stride 16) and those blocks train too,
their batch-norm statistics kept as pretrained.

The epochs, losses, pose draws, validation, checkpoints and ``--resume`` are those of
`rewag_ros.train.trainer` (the validation runs the whole model on un-randomized crops).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from rewag_ros.base.config import dump_config, replace, to_dict
from rewag_ros.base.errors import ConfigError, DataError
from rewag_ros.base.frames import bearing_deg_to_yaw
from rewag_ros.model.preprocess import panorama_crop
from rewag_ros.model.siamese import RewagModel
from rewag_ros.model.weights import build_model, load_state, read_weights, save_model
from rewag_ros.train import trainer as T
from rewag_ros.train.array_cache import cached_array, content_key
from rewag_ros.train.augment import photometric, tilt
from rewag_ros.train.dataset import PairBatch, VigorPairs, images_to_tensor
from rewag_ros.train.evaluation import retrieval

# Model settings that do not change the backbone features (the variants share one cache).
_HEAD_ONLY = ('variant', 'head', 'heads', 'channels', 'head_chunk', 'tile_size_m')


def backbone_head(bb: nn.Module, x: torch.Tensor, k: int) -> torch.Tensor:
    """Run all but the last ``k`` blocks (the cached part): ``(B, 3, H, W) -> (B, c, h, w)``."""
    if not k:
        return bb(x)
    x = torch.nn.functional.relu6(bb._bn0(bb._conv_stem(x)))
    for b in bb._blocks[:len(bb._blocks) - k]:
        x = b(x)
    return x


def backbone_tail(bb: nn.Module, x: torch.Tensor, k: int) -> torch.Tensor:
    """Run the last ``k`` (trained) blocks on cached features."""
    for b in (bb._blocks[len(bb._blocks) - k:] if k else []):
        x = b(x)
    return x


def cut_channels(bb: nn.Module, k: int) -> int:
    """Channels of the cached features when the last ``k`` blocks are trained."""
    if not k:
        return bb.out_channels
    first = bb._blocks[len(bb._blocks) - k]
    conv = first._expand_conv if first.has_expand else first._depthwise_conv
    return conv.in_channels


class HeadStep(nn.Module):
    """`trainer.TrainStep` on cached features: the trained backbone tail, reduce convs, SAFA."""

    def __init__(self, model: RewagModel, k: int = 0):
        super().__init__()
        self.model, self.k = model, k

    def forward(self, ground, sats, pose_pos, pose_wrong, pose_semi=None):
        """Embeddings from features ``ground (B, c, h, w)`` and ``sats (S, c, h', w')``."""
        m = self.model
        base = m.ground_reduce(backbone_tail(m.ground_backbone, ground, self.k))
        g_pos = m.ground_head_reference(base, pose_pos)
        g_wrong = m.ground_head_reference(base, pose_wrong)
        g_semi = None if pose_semi is None else m.ground_head_reference(base, pose_semi)
        sat = m.sat_safa(m.sat_reduce(backbone_tail(m.sat_backbone, sats, self.k)))
        return g_pos, g_wrong, g_semi, sat


def crop_bearings(n: int, headings: int, seed: int) -> np.ndarray:
    """Bearings ``(n, headings)`` deg: evenly spaced with a random phase per panorama."""
    phase = np.random.default_rng([seed, 7]).uniform(0.0, 360.0 / headings, (n, 1))
    return (phase + np.arange(headings) * 360.0 / headings) % 360.0


@torch.no_grad()
def features(model: RewagModel, data: VigorPairs, cfg: T.TrainConfig, cache_dir=None,
             progress: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Backbone features of the randomized ground crops and tiles (see the module docstring).

    Returns ``ground (M*H, Cb, h, w)``, ``bearings (M, H)`` deg, ``sats (T, Cb, h', w')``.
    """
    mc, rc, hn = cfg.model, cfg.randomization, cfg.feature_headings
    m, t = len(data), len(data.sats)
    bearings = crop_bearings(m, hn, cfg.seed)
    k = cfg.trainable_blocks
    cb = cut_channels(model.ground_backbone, k)
    gshape, sshape = (m * hn, cb, *mc.ground_feat_hw), (t, cb, *mc.sat_feat_hw)
    inputs = {k: v for k, v in to_dict(mc).items() if k not in _HEAD_ONLY}
    key = content_key([str(r) for r in data.roots], [len(data), t], inputs, to_dict(rc),
                      hn, cfg.seed, cfg.pano_width, cfg.train_split, cfg.max_train_pairs, k)
    model.eval()

    def fill_ground(out: np.ndarray) -> None:
        for s in tqdm(range(0, m, 16), desc='ground features', disable=not progress,
                      mininterval=5):
            crops = []
            for i in range(s, min(m, s + 16)):
                rng = np.random.default_rng([cfg.seed, i, 1])
                for h in range(hn):
                    hfov = float(np.round(rng.uniform(*rc.hfov_deg))) if rc.enabled \
                        else mc.ground_hfov_deg
                    img = panorama_crop(data.panos[i], bearings[i, h],
                                        replace(mc, ground_hfov_deg=hfov))
                    crops.append(photometric(tilt(img, hfov, rng, rc), rng, rc))
            x = images_to_tensor(np.stack(crops), mc)
            out[s * hn:s * hn + len(crops)] = backbone_head(model.ground_backbone, x, k).numpy()

    def fill_sats(out: np.ndarray) -> None:
        for s in tqdm(range(0, t, 32), desc='tile features', disable=not progress,
                      mininterval=5):
            tiles = [photometric(data.sats[j], np.random.default_rng([cfg.seed, j, 2]), rc)
                     for j in range(s, min(t, s + 32))]
            out[s:s + len(tiles)] = backbone_head(
                model.sat_backbone, images_to_tensor(np.stack(tiles), mc), k).numpy()

    ground = cached_array(cache_dir, 'feat_ground', key, gshape, fill_ground, np.float16)
    sats = cached_array(cache_dir, 'feat_sats', key, sshape, fill_sats, np.float16)
    return ground, bearings, sats


def feature_batch(data: VigorPairs, ground: np.ndarray, bearings: np.ndarray,
                  sats: np.ndarray, rows: np.ndarray, rng: np.random.Generator) -> PairBatch:
    """Return the `PairBatch` of feature ``rows (B,)`` (row = panorama * headings + heading)."""
    hn = bearings.shape[1]
    idx = rows // hn
    yaw = bearing_deg_to_yaw(bearings[idx, rows % hn])
    p = data.poses(idx, yaw, rng)
    f = (lambda a: torch.from_numpy(np.asarray(a, dtype=np.float32)))
    ids = p['ids']
    return PairBatch(ground=f(ground[rows]),
                     sat_pos=f(sats[ids[:, 0]]), sat_semi=f(sats[p['semi_ids']]),
                     pose_pos=f(p['pos']), pose_semi=f(p['semi']), pose_wrong=f(p['wrong']),
                     tile_pos=torch.from_numpy(ids[:, 0]),
                     tile_semi=torch.from_numpy(p['semi_ids']), containing=torch.from_numpy(ids))


def main(cfg: T.TrainConfig, data, out: str | Path, resume: bool = False, progress: bool = True,
         stop_after_epochs: int | None = None, cache_dir=None) -> Path:
    """`trainer.main` for ``freeze_backbone: true`` (single process); returns the weights."""
    if not cfg.model.pretrained:
        raise ConfigError('freeze_backbone: true needs model.pretrained: true (a frozen random '
                          'backbone learns nothing)')
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out, ckpt = Path(out), Path(out) / 'checkpoint'
    train = VigorPairs(data, cfg.train_split, cfg.model, cfg.cities, cfg.pano_width,
                       cfg.max_train_pairs, progress=progress, cache_dir=cache_dir)
    try:
        val = VigorPairs(data, cfg.val_split, cfg.model, cfg.cities, cfg.pano_width,
                         cfg.max_val_pairs, progress=progress, all_tiles=True,
                         cache_dir=cache_dir)
    except DataError:
        val = train
    model = build_model(cfg.model, seed=cfg.seed)
    k = cfg.trainable_blocks
    if k and not hasattr(model.ground_backbone, '_blocks'):
        raise ConfigError(f'trainable_blocks: {k} needs backbone efficientnet_lite0, not '
                          f'{cfg.model.backbone}')
    for bb in (model.ground_backbone, model.sat_backbone):
        bb.requires_grad_(False)
        for b in (bb._blocks[len(bb._blocks) - k:] if k else []):
            b.requires_grad_(True)
    ground, bearings, sats = features(model, train, cfg, cache_dir, progress)
    with torch.no_grad():            # validation tiles: backbone once, heads every epoch
        val_sats = torch.cat([backbone_head(model.sat_backbone,
                                            images_to_tensor(val.sats[s:s + 64], cfg.model), k)
                              for s in range(0, len(val.sats), 64)])
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    history: list[dict] = []
    start = 0
    if resume and (ckpt / 'state.json').is_file():
        mcfg, state, _ = read_weights(ckpt / 'model.safetensors')
        diff = T.config_diff(cfg.model, mcfg, ignore=('pretrained',))
        if diff:
            raise ConfigError(f'--resume: {ckpt} was trained with a different model config: '
                              f'{diff}; resume with the same model settings or start a new run')
        load_state(model, state, str(ckpt))
        T._load_optimizer(opt, ckpt / 'optim.safetensors')
        st = json.loads((ckpt / 'state.json').read_text())
        start, history = st['epoch'] + 1, st['history']
    out.mkdir(parents=True, exist_ok=True)
    ckpt.mkdir(exist_ok=True)
    dump_config(cfg, out / 'config.yaml')
    step_mod = HeadStep(model, k)
    n = len(ground)
    steps = n // cfg.batch_size
    if cfg.steps_per_epoch:
        steps = min(steps, cfg.steps_per_epoch) if steps else cfg.steps_per_epoch
    if steps < 1:
        raise DataError(f'{n} training crops are too few for batch size {cfg.batch_size}')
    total = cfg.epochs_triplet + cfg.epochs_trinomial
    end = total if stop_after_epochs is None else min(total, stop_after_epochs)
    for epoch in range(start, end):
        stage = 'triplet' if epoch < cfg.epochs_triplet else 'trinomial'
        for g in opt.param_groups:
            g['lr'] = T._lr_at(cfg, epoch)
        perm = np.random.default_rng([cfg.seed, epoch]).permutation(n)
        brng = np.random.default_rng([cfg.seed, epoch, 0, 1])
        model.train()
        model.ground_backbone.eval()        # batch-norm statistics stay the pretrained ones
        model.sat_backbone.eval()
        t0 = time.perf_counter()
        logs = []
        bar = tqdm(range(steps), desc=f'epoch {epoch + 1}/{total} {stage}',
                   disable=not progress, mininterval=2)
        for s in bar:
            rows = perm[(s * cfg.batch_size) % n:][:cfg.batch_size]
            if len(rows) < cfg.batch_size:
                rows = np.concatenate([rows, perm[:cfg.batch_size - len(rows)]])
            b = feature_batch(train, ground, bearings, sats, rows, brng)
            loss, log = T.batch_loss(step_mod, b, stage, cfg.loss, torch.device('cpu'))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            logs.append(log)
            bar.set_postfix(loss=f'{log["loss"]:.3f}', pose=f'{log["pose"]:.3f}')
        model.eval()
        with torch.no_grad():
            tiles = model.sat_safa(model.sat_reduce(backbone_tail(model.sat_backbone,
                                                                  val_sats, k)))
        metrics, _ = retrieval(model, val, seed=cfg.seed + 12345, max_queries=cfg.max_val_pairs,
                               tiles=tiles)
        T.end_epoch(cfg, epoch, stage, logs, metrics, t0, history, model, opt, ckpt, progress)
    if end < total:
        return ckpt / 'model.safetensors'
    weights = out / 'model.safetensors'
    save_model(model, weights, extra={'train_config': json.dumps(to_dict(cfg))})
    (out / 'metrics.json').write_text(json.dumps({'history': history,
                                                  'final': history[-1] if history else None,
                                                  'world_size': 1}, indent=2))
    if history:
        T.plot_curve(history, out / 'training_curve.png')
    return weights
