"""
Pose-aware SAFA head (spatial-aware feature aggregation with the pose appended).

For a feature map F: (C, h, w) -> (C, n), n = h*w, and a pose p = (dx, dy, cos psi, sin psi)
(masked per variant), head k (of K) computes

    m    = max_c F[c, :]                                  (n,)   channel max-pool
    z_k  = relu(W1_k [m; p] + b1_k)                       (n/2,) = relu(W1m_k m + W1p_k p + b1_k)
    a_k  = W2_k z_k + b2_k                                (n,)   spatial attention (no softmax)
    e_k  = F a_k                                          (C,)
    e    = concat_k e_k / ||concat_k e_k||                (K*C,)

i.e. the 4 pose numbers are concatenated to the max-pooled map m before the first linear layer
of every head. The satellite branch uses the same module with ``pose_dim = 0``.

Fast exact path (one frame, many poses): ``u_k = W1m_k m + b1_k`` and ``A_k = F W2_k``,
``c_k = F b2_k`` are computed once per frame; per pose only ``z_k = relu(u_k + W1p_k p)``
(4 -> n/2) and ``e_k = A_k z_k + c_k`` ((n/2) -> C) remain: O(K * n/2 * (4 + C)) per pose
instead of O(K * n * (n/2 + C)), and identical up to float rounding.

With ``linear=True`` (no ReLU, as in SAFA's original head) the embedding is affine in the pose,
``e(p) = e0 + p J`` (`affine`), so a cosine against a tile needs only ``e0 . t``, ``J t`` per
tile and the F x F Gram ``J J^T`` per frame (F pose inputs): O(1) per pose, whatever K and C.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class PoseSAFA(nn.Module):
    """K pose-conditioned SAFA heads over an (h, w) feature map with C channels."""

    def __init__(self, n: int, heads: int, pose_dim: int, linear: bool = False):
        super().__init__()
        hid = max(n // 2, 1)
        self.n, self.heads, self.hid, self.pose_dim = n, heads, hid, pose_dim
        self.linear = linear          # no ReLU between the two layers (SAFA's original head)
        b1 = 1.0 / math.sqrt(n + pose_dim)
        b2 = 1.0 / math.sqrt(hid)
        self.w1m = nn.Parameter(torch.empty(heads, hid, n).uniform_(-b1, b1))
        if pose_dim:
            self.w1p = nn.Parameter(torch.empty(heads, hid, pose_dim).uniform_(-b1, b1))
        else:
            self.register_parameter('w1p', None)
        self.b1 = nn.Parameter(torch.empty(heads, hid).uniform_(-b1, b1))
        self.w2 = nn.Parameter(torch.empty(heads, n, hid).uniform_(-b2, b2))
        self.b2 = nn.Parameter(torch.empty(heads, n).uniform_(-b2, b2))

    def _pose_term(self, poses: torch.Tensor | None, p: int) -> torch.Tensor:
        """W1p_k p for every pose: (P, K, hid) (zeros when the head has no pose input)."""
        if self.pose_dim == 0 or poses is None:
            return self.b1.new_zeros(p, self.heads, self.hid)
        return torch.einsum('pj,khj->pkh', poses, self.w1p)

    def forward(self, feat: torch.Tensor, poses: torch.Tensor | None = None) -> torch.Tensor:
        """
        Run the reference (materialising) path.

        ``feat: (B, C, h, w)`` with B == P (paired) or B == 1 (broadcast), ``poses: (P, 4)`` or
        None -> L2-normalised embeddings ``(P, K*C)``.
        """
        b, c = feat.shape[:2]
        f = feat.reshape(b, c, -1)                                     # (B, C, n)
        m = f.amax(dim=1)                                              # (B, n)
        p = poses.shape[0] if poses is not None else b
        u = torch.einsum('bn,khn->bkh', m, self.w1m) + self.b1         # (B, K, hid)
        z = u + self._pose_term(poses, p)                              # (P, K, hid)
        z = z if self.linear else torch.relu(z)
        a = torch.einsum('pkh,knh->pkn', z, self.w2) + self.b2         # (P, K, n)
        e = torch.einsum('bcn,pkn->pkc', f, a) if b == 1 else torch.einsum('pcn,pkn->pkc', f, a)
        e = e.reshape(p, -1)
        return e / e.norm(dim=1, keepdim=True).clamp_min(1e-12)

    def precompute(self, feat: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """
        Per-frame terms of the fast path for ``feat: (1, C, h, w)``.

        Returns ``u (K*hid,)``, ``W1p (4, K*hid)``, ``A^T (K, hid, C)``, ``c (K*C,)``.
        """
        c = feat.shape[1]
        f = feat.reshape(c, -1)                                        # (C, n)
        m = f.amax(dim=0)                                              # (n,)
        u = (torch.einsum('n,khn->kh', m, self.w1m) + self.b1).reshape(-1)
        w1p = None if self.w1p is None else self.w1p.permute(2, 0, 1).reshape(self.pose_dim, -1)
        at = torch.einsum('cn,knh->khc', f, self.w2)                   # (K, hid, C)
        cc = torch.einsum('cn,kn->kc', f, self.b2).reshape(-1)         # (K*C,)
        return u, w1p, at, cc

    def affine(self, pre: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """
        Linear head only: ``e(p) = e0 + p @ J`` exactly; returns ``e0 (K*C,)``, ``J (F, K*C)``.

        From `precompute`: ``e0 = A (u) + c`` and ``J[j] = A (W1p[j])`` per head.
        """
        u, w1p, at, cc = pre
        k, hid, _ = at.shape
        e0 = torch.einsum('kh,khc->kc', u.view(k, hid), at).reshape(-1) + cc
        jac = torch.einsum('jkh,khc->jkc', w1p.view(-1, k, hid), at).reshape(w1p.shape[0], -1)
        return e0, jac

    def fast_unnormalised(self, pre: tuple[torch.Tensor, ...],
                          poses: torch.Tensor) -> torch.Tensor:
        """
        Un-normalised embeddings ``(P, K*C)`` of one frame for ``poses (P, 4)``.

        Keep P to a few thousand per call (cache-sized chunks are fastest).
        """
        u, w1p, at, cc = pre
        p = poses.shape[0]
        if self.pose_dim == 0:
            z = (u if self.linear else torch.relu(u)).expand(p, -1)
        else:
            z = torch.addmm(u, poses, w1p)                             # (P, K*hid)
            z = z if self.linear else z.relu_()
        e = torch.einsum('pkh,khc->pkc', z.reshape(p, self.heads, self.hid), at)
        return e.reshape(p, -1).add_(cc)
