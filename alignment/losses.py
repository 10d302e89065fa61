"""Temporal cycle-consistency losses: TCC (Dwibedi et al. 2019) and the GTCC extensions (Donahue &
Elhamifar, CVPR 2024) as implemented here.

For embeddings `u` (N, d) of one episode and `v` (M, d) of another:

1. soft nearest neighbours: alpha_ij = softmax_j(-|u_i - v_j|^2 / (tau d)), with frames of `v` that
   the drop head marks as unmatched down-weighted by (1 - q_j);
2. GTCC: the matching distribution alpha_i. over v's frame indices is modelled by a K-component
   Gaussian mixture (a few EM steps, responsibilities held fixed for the gradient), giving K soft
   neighbours v~_ik (one per mode: a frame can match several moments, e.g. before and after a pause)
   with weights pi_ik; K = 1 is TCC's single soft neighbour;
3. cycle back: beta_ikl = softmax_l(-|v~_ik - u_l|^2 / (tau d)), mean mu_ik and variance s2_ik of the
   returned index; TCC's regression with variance: exp(-log s2) (i - mu)^2 + lambda log s2;
4. learned drop: frame i of u counts with weight (1 - p_i), p_i its drop probability, and a penalty
   `drop_weight * mean(p)` keeps the head from dropping everything.

The loss is symmetric (u -> v -> u and v -> u -> v). Indices are normalised by episode length so
that losses of short and long episodes are comparable.
"""

from __future__ import annotations

import torch

EM_STEPS = 3


def _logits(a: torch.Tensor, b: torch.Tensor, tau: float) -> torch.Tensor:
    return -torch.cdist(a, b).pow(2) / (tau * a.shape[1])


def mixture_neighbours(alpha: torch.Tensor, v: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """K soft neighbours (N, K, d) and their weights (N, K) from matching distributions alpha (N, M)."""
    n, m = alpha.shape
    if k == 1:
        return (alpha @ v).unsqueeze(1), torch.ones(n, 1, dtype=v.dtype)
    pos = torch.arange(m, dtype=v.dtype)
    with torch.no_grad():
        a = alpha.detach()
        cdf = a.cumsum(1)
        q = (torch.arange(k, dtype=v.dtype) + 0.5) / k
        mu = torch.searchsorted(cdf.contiguous(), q.expand(n, k).contiguous()).clamp(max=m - 1).to(v.dtype)
        var = torch.full((n, k), (m / (2 * k)) ** 2, dtype=v.dtype)
        w = torch.full((n, k), 1.0 / k, dtype=v.dtype)
        for _ in range(EM_STEPS):
            logp = torch.log(w + 1e-9).unsqueeze(1) - 0.5 * (pos.view(1, m, 1) - mu.unsqueeze(1)).pow(2) / \
                var.unsqueeze(1) - 0.5 * torch.log(var).unsqueeze(1)
            r = torch.softmax(logp, dim=2)  # (N, M, K) responsibilities
            mass = (a.unsqueeze(2) * r).sum(1) + 1e-9  # (N, K)
            w = mass / mass.sum(1, keepdim=True)
            mu = (a.unsqueeze(2) * r * pos.view(1, m, 1)).sum(1) / mass
            var = ((a.unsqueeze(2) * r * (pos.view(1, m, 1) - mu.unsqueeze(1)).pow(2)).sum(1) / mass).clamp(min=0.25)
    weighted = alpha.unsqueeze(2) * r  # gradient flows through alpha and v
    mass = weighted.sum(1) + 1e-9
    nbrs = torch.einsum("nmk,md->nkd", weighted, v) / mass.unsqueeze(2)
    return nbrs, w


def cycle_loss(u: torch.Tensor, v: torch.Tensor, p_u: torch.Tensor, q_v: torch.Tensor, *, tau: float, mixture: int,
               variance_weight: float) -> torch.Tensor:
    """One direction u -> v -> u; `p_u` (N,) and `q_v` (M,) drop probabilities."""
    n = u.shape[0]
    alpha = torch.softmax(_logits(u, v, tau) + torch.log1p(-q_v.clamp(max=0.999)).unsqueeze(0), dim=1)
    nbrs, w = mixture_neighbours(alpha, v, mixture)  # (N, K, d), (N, K)
    k = nbrs.shape[1]
    beta = torch.softmax(_logits(nbrs.reshape(n * k, -1), u, tau), dim=1)  # (N K, N)
    idx = torch.arange(n, dtype=u.dtype) / max(n - 1, 1)
    mu = beta @ idx
    var = beta @ idx.pow(2) - mu.pow(2)
    log_var = torch.log(var.clamp(min=1e-6))
    target = idx.repeat_interleave(k)
    per = torch.exp(-log_var) * (target - mu).pow(2) + variance_weight * log_var
    per = (per.view(n, k) * w).sum(1)
    keep = 1.0 - p_u
    return (per * keep).sum() / keep.sum().clamp(min=1e-6)


def gtcc_loss(u, v, drop_u, drop_v, cfg) -> torch.Tensor:
    """Symmetric GTCC loss of two episodes' embeddings (N, d), (M, d) and drop logits (N,), (M,)."""
    p, q = torch.sigmoid(drop_u), torch.sigmoid(drop_v)
    kw = dict(tau=cfg.temperature, mixture=cfg.mixture, variance_weight=cfg.variance_weight)
    loss = 0.5 * (cycle_loss(u, v, p, q, **kw) + cycle_loss(v, u, q, p, **kw))
    return loss + cfg.drop_weight * 0.5 * (p.mean() + q.mean())
