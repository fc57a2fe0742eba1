"""
Losses: soft-margin triplet (stage 1) and the trinomial loss of WAG/ReWAG eq. (2) (stage 2).

How the pairs are formed for the pose-aware network (`rewag_ros.train.dataset`):

* **positive** (g_i, t_i): panorama i's 90 deg crop at a random compass heading, with its TRUE
  pose relative to the centre of its positive tile t_i (VIGOR's first tile: the tile whose
  central ``tile_size_m`` square contains the panorama), against t_i.
* **semi-positive** (g_i, t'_i): the same crop with its true pose relative to one of the three
  other tiles t'_i whose satellite footprint contains the panorama (VIGOR's semi-positives: the
  panorama is inside the image but outside its central tile square).
* **negatives** (g_i, t_j): the crop with its true pose against the tiles of the other
  panoramas in the batch ("other tiles, true offset"); pairs where t_j is one of panorama i's
  four containing tiles are masked out, never used as negatives.
* **pose negatives** (g_i with a WRONG pose, t_i): same crop and tile, but the offset shifted by
  15-45 m and/or the heading rotated by 60-300 deg. They enter as a ranking term
  (true pose must beat wrong pose on the same tile), so a variant that cannot see the perturbed
  pose entries (``wag``: none; ``heading_only``: not the offset) gets exactly zero gradient from
  them: all three variants are trained by the same code on the same batches.

Distances are squared L2 between unit vectors, ``d = 2 - 2 cos``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from rewag_ros.base.config import param
from rewag_ros.base.errors import ShapeError


@dataclass(frozen=True)
class LossConfig:
    """Loss hyper-parameters (trinomial margins are on cosine similarity)."""

    alpha: float = param(10.0, 'soft-margin triplet scale (SAFA / ReWAG)', (0.0, None))
    alpha_p: float = param(10.0, 'trinomial loss scale of the positive term', (0.0, None))
    alpha_n: float = param(40.0, 'trinomial loss scale of the negative term', (0.0, None))
    alpha_semi: float = param(10.0, 'trinomial loss scale of the semi-positive term',
                              (0.0, None))
    m_p: float = param(0.8, 'positive margin (cosine similarity)', (-1.0, 1.0))
    m_n: float = param(0.4, 'negative margin (cosine similarity)', (-1.0, 1.0))
    m_semi: float = param(0.6, 'semi-positive margin (cosine similarity)', (-1.0, 1.0))
    pose_weight: float = param(1.0, 'weight of the pose-negative ranking term', (0.0, None))


def soft_margin_triplet(sim: torch.Tensor, neg_mask: torch.Tensor,
                        alpha: float = 10.0) -> torch.Tensor:
    """
    Soft-margin triplet loss in both directions over a batch similarity matrix.

    ``sim (B, B)``: cosine of ground i vs tile j, positives on the diagonal; ``neg_mask (B, B)``
    bool, True where (i, j) may be used as a negative. Loss per triplet
    ``log(1 + exp(alpha * (d_pos - d_neg)))``, d = 2 - 2 cos; ground->satellite triplets
    (row-wise negatives) and satellite->ground (column-wise) are averaged separately, then
    summed.
    """
    if sim.ndim != 2 or sim.shape[0] != sim.shape[1] or neg_mask.shape != sim.shape:
        raise ShapeError(f'soft_margin_triplet: sim and neg_mask must be (B, B), got '
                         f'{tuple(sim.shape)} and {tuple(neg_mask.shape)}')
    d = 2.0 - 2.0 * sim
    pos = d.diagonal()
    g2s = F.softplus(alpha * (pos[:, None] - d))
    s2g = F.softplus(alpha * (pos[None, :] - d))
    n = neg_mask.sum().clamp_min(1)
    return (g2s * neg_mask).sum() / n + (s2g * neg_mask).sum() / n


def pose_ranking(sim_true: torch.Tensor, sim_wrong: torch.Tensor,
                 alpha: float = 10.0) -> torch.Tensor:
    """Soft-margin ranking of the true pose over a wrong pose on the same tile: ``(P,) -> ()``."""
    if sim_true.shape != sim_wrong.shape:
        raise ShapeError('pose_ranking: sim_true and sim_wrong must have the same shape')
    return F.softplus(alpha * ((2 - 2 * sim_true) - (2 - 2 * sim_wrong))).mean()


def trinomial(sim_pos: torch.Tensor, sim_semi: torch.Tensor, sim_neg: torch.Tensor,
              neg_mask: torch.Tensor, cfg: LossConfig) -> torch.Tensor:
    """
    Trinomial loss (WAG eq. (2)), per ground query i, averaged over the batch.

    ``sim_pos (B,)``, ``sim_semi (B, S)``, ``sim_neg (B, N)`` with ``neg_mask (B, N)``::

        L_i = 1/a_p    log(1 + sum_pos  exp(-a_p    (s - m_p)))
            + 1/a_semi log(1 + sum_semi exp(-a_semi (s - m_semi)))
            + 1/a_n    log(1 + sum_neg  exp( a_n    (s - m_n)))

    i.e. multi-similarity terms pulling positives above m_p, semi-positives above the lower
    margin m_semi, and pushing negatives below m_n.
    """
    b = sim_pos.shape[0]
    if sim_pos.shape != (b,) or sim_semi.shape[0] != b or sim_neg.shape != neg_mask.shape \
            or sim_neg.shape[0] != b:
        raise ShapeError('trinomial: expected sim_pos (B,), sim_semi (B, S), sim_neg and '
                         'neg_mask (B, N)')

    def lse_term(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        # log(1 + sum exp(x)) computed stably, with masked entries excluded.
        if mask is not None:
            x = x.masked_fill(~mask, float('-inf'))
        zeros = x.new_zeros(x.shape[0], 1)
        return torch.logsumexp(torch.cat([zeros, x], dim=1), dim=1)

    lp = lse_term(-cfg.alpha_p * (sim_pos[:, None] - cfg.m_p), None) / cfg.alpha_p
    ls = lse_term(-cfg.alpha_semi * (sim_semi - cfg.m_semi), None) / cfg.alpha_semi
    ln = lse_term(cfg.alpha_n * (sim_neg - cfg.m_n), neg_mask) / cfg.alpha_n
    return (lp + ls + ln).mean()
