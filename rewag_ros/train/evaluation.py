"""
Pair retrieval evaluation (`rewag eval-pairs` and the trainer's validation).

Protocol: every panorama of the split is a query: its 90 deg crop at a compass heading drawn
from ``seed`` (deterministic per query), embedded with its TRUE pose relative to its positive
tile. The gallery is every tile of the split's cities (``splits/<City>/satellite_list.txt`` or
the ``<City>/satellite`` folder), each embedded once by the satellite branch. A pose-aware query
is compared with every tile under the same pose (the particle-filter situation: a particle at
the same place inside another tile).

With ``headings`` (`rewag eval-pairs --headings 0,90,180,270`) every panorama gives one query
per listed compass bearing instead (a perspective-only panorama, e.g. Dayton: its given one).

Metrics: R@1, R@5, R@1% (positive tile ranked within the top 1 / 5 / 1 % of the gallery),
``hit_rate`` (top-1 tile is the positive or a semi-positive: its footprint contains the
panorama) and ``pose_acc`` (fraction of queries whose true pose scores higher on the positive
tile than the pose shifted 30 m in a random direction; ties count 1/2, so 0.5 = pose-blind);
``pose_acc_other_tile`` is the same test on a random *other* tile, where the true pose has no
advantage: a value near ``pose_acc`` means a pose prior (e.g. "near the tile centre"), not
image evidence.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from rewag_ros.model.siamese import RewagModel
from rewag_ros.train.dataset import VigorPairs, images_to_tensor, pose_vector

POSE_TEST_SHIFT_M = 30.0


@torch.no_grad()
def embed_tiles(model: RewagModel, data: VigorPairs, batch: int = 64) -> torch.Tensor:
    """Satellite embeddings of the whole gallery: ``(T, D)``."""
    out = []
    for s in range(0, len(data.sats), batch):
        out.append(model.embed_satellite(images_to_tensor(data.sats[s:s + batch], model.cfg)))
    return torch.cat(out)


def query_list(data: VigorPairs, n: int, headings=None) -> tuple[np.ndarray, np.ndarray | None]:
    """
    Return the queries of the first ``n`` panoramas: ``(panorama (Q,), bearing deg (Q,) | None)``.

    Without ``headings`` one query per panorama at a seeded random bearing (None); with them,
    one per panorama and heading, except one at its given bearing for perspective-only data.
    """
    if not headings:
        return np.arange(n), None
    pidx, bear = [], []
    for i in range(n):
        given = data.given_bearing[i]
        for h in ([given] if not np.isnan(given) else headings):
            pidx.append(i)
            bear.append(float(h))
    return np.array(pidx, dtype=np.int64), np.array(bear)


@torch.no_grad()
def retrieval(model: RewagModel, data: VigorPairs, seed: int = 0, max_queries: int = 0,
              batch: int = 64, headings=None,
              tiles: torch.Tensor | None = None) -> tuple[dict, dict]:
    """
    Run the protocol of the module docstring; return (metrics, similarity samples).

    ``tiles (T, D)``: the gallery's embeddings when already known (default: `embed_tiles`).
    """
    was_training = model.training
    model.eval()
    try:
        tiles = embed_tiles(model, data, batch) if tiles is None else tiles
        n_pano = len(data) if not max_queries else min(max_queries, len(data))
        qpano, qbear = query_list(data, n_pano, headings)
        n = len(qpano)
        qidx = np.arange(n)
        rng = np.random.default_rng(seed)
        other_rng = np.random.default_rng([seed, 1])      # own stream: rng's draws unchanged
        ranks, hits, pose_ok, prior_ok = [], [], [], []
        pos_s, semi_s, neg_s = [], [], []
        t = tiles.shape[0]
        for s in range(0, n, batch):
            idx = qpano[qidx[s:s + batch]]
            b = data.batch(idx, rng, augment=False,
                           bearings=None if qbear is None else qbear[s:s + batch])
            base = model.ground_base(b.ground)
            q = model.ground_head_reference(base, b.pose_pos)           # (b, D)
            sim = q @ tiles.T                                            # (b, T)
            pos = sim.gather(1, b.tile_pos[:, None])[:, 0]
            ranks.append((sim > pos[:, None]).sum(1))
            top = sim.argmax(1)
            hits.append((b.containing == top[:, None]).any(1))
            semi = sim.gather(1, b.containing[:, 1:])
            mask = torch.ones_like(sim, dtype=torch.bool)
            mask.scatter_(1, b.containing, False)
            pos_s.append(pos)
            semi_s.append(semi.reshape(-1))
            neg = sim[mask].reshape(-1)
            neg_s.append(neg[torch.from_numpy(rng.choice(len(neg), min(len(neg), 50 * len(idx)),
                                                         replace=False))])
            ang = rng.uniform(0.0, 2 * math.pi, len(idx))
            shift = np.stack([np.cos(ang), np.sin(ang)], 1) * POSE_TEST_SHIFT_M
            yaw = np.arctan2(b.pose_pos[:, 3].numpy(), b.pose_pos[:, 2].numpy())
            wrong = pose_vector(data.offsets_m[idx, 0] + shift, yaw, model.cfg.tile_size_m)
            qw = model.ground_head_reference(base, torch.from_numpy(wrong))
            tp = tiles[b.tile_pos]
            diff = (q * tp).sum(1) - (qw * tp).sum(1)
            pose_ok.append((diff > 1e-6).float() + 0.5 * (diff.abs() <= 1e-6).float())
            if t > 1:                    # the same test on another tile: a pose prior passes it
                other = (b.tile_pos + torch.from_numpy(other_rng.integers(1, t, len(idx)))) % t
                to = tiles[other]
                dw = (q * to).sum(1) - (qw * to).sum(1)
                prior_ok.append((dw > 1e-6).float() + 0.5 * (dw.abs() <= 1e-6).float())
        rank = torch.cat(ranks)
        k1 = max(1, round(t * 0.01))
        metrics = {
            'queries': int(n), 'gallery': int(t), 'tiles': int(t), 'panoramas': int(n_pano),
            'headings': [float(h) for h in headings] if headings else 'random',
            'r@1': float((rank < 1).float().mean()),
            'r@5': float((rank < 5).float().mean()),
            'r@1%': float((rank < k1).float().mean()),
            'hit_rate': float(torch.cat(hits).float().mean()),
            'pose_acc': float(torch.cat(pose_ok).mean()),
            'pose_acc_other_tile': float(torch.cat(prior_ok).mean()) if prior_ok else 0.5,
            'median_rank': float(rank.float().median()),
        }
        sims = {'positive': torch.cat(pos_s).numpy(), 'semi_positive': torch.cat(semi_s).numpy(),
                'negative': torch.cat(neg_s).numpy()}
        metrics.update({f'mean_sim_{k}': float(v.mean()) for k, v in sims.items()})
        return metrics, sims
    finally:
        model.train(was_training)


def similarity_histogram(sims: dict, path: str | Path, title: str = '') -> Path:
    """Write a PNG histogram of positive / semi-positive / negative similarities."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    bins = np.linspace(-1, 1, 81)
    for name, color in (('negative', 'tab:red'), ('semi_positive', 'tab:orange'),
                        ('positive', 'tab:green')):
        if len(sims.get(name, [])):
            ax.hist(sims[name], bins=bins, density=True, alpha=0.5, color=color,
                    label=f'{name} (n={len(sims[name])})')
    ax.set_xlabel('cosine similarity')
    ax.set_ylabel('density')
    ax.set_title(title or 'pair similarities')
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(weights: str | Path, data_root: str | Path | list, out: str | Path,
         variant: str | None = None, split: str = 'same_area_balanced_test.txt',
         seed: int = 0, max_queries: int = 0, pano_width: int = 512, headings=None) -> Path:
    """``rewag eval-pairs``: metrics JSON + histogram PNG in ``out``; returns the JSON path."""
    from rewag_ros.base.config import to_dict
    from rewag_ros.model.weights import load_model, read_weights
    trained_cfg, _, _ = read_weights(weights)
    model = load_model(weights, variant=variant)
    data = VigorPairs(data_root, split, model.cfg, pano_width=pano_width, all_tiles=True)
    metrics, sims = retrieval(model, data, seed=seed, max_queries=max_queries,
                              headings=headings)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    roots = data_root if isinstance(data_root, (list, tuple)) else [data_root]
    metrics.update({'weights': str(weights), 'data': [str(r) for r in roots], 'split': split,
                    'seed': seed, 'trained_variant': trained_cfg.variant,
                    'eval_variant': model.cfg.variant, 'model_identity': model.identity,
                    'model_config': to_dict(model.cfg)})
    similarity_histogram(sims, out / 'similarity_histogram.png',
                         f'{model.cfg.variant}: R@1 {metrics["r@1"]:.3f} '
                         f'R@5 {metrics["r@5"]:.3f} R@1% {metrics["r@1%"]:.3f}')
    path = out / 'metrics.json'
    path.write_text(json.dumps(metrics, indent=2))
    return path
