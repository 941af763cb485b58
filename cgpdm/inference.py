"""Latent inference for a CGPDM: ``encode`` (MAP latents of observations, an optional Gaussian
prior), solved for all rows at once by a vectorised dense BFGS with per-row Armijo backtracking
(:func:`batched_bfgs`) from several warm starts (:func:`warm_starts`).

The functions take the model's parts: its :class:`~cgpdm.parameters.ParameterSet`,
:class:`~cgpdm.data.TrainingData` and :class:`~cgpdm.posterior.Posterior`.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from cgpdm import linalg
from cgpdm.data import TrainingData
from cgpdm.parameters import ParameterSet
from cgpdm.posterior import Posterior
from cgpdm.variational import SparsePosterior

__all__ = ["ENCODE_CANDIDATES", "EncodeObjective", "batched_bfgs", "Prior", "encode", "value_and_grad", "warm_starts"]

ENCODE_CANDIDATES = 8  # nearest training latents scored by encode's objective for its best start

#: ``encode``'s Gaussian prior on the latents: ``(mean [B, d], var [B, d])`` or ``None``.
Prior = tuple[torch.Tensor, torch.Tensor] | None


def encode(params: ParameterSet, data: TrainingData, post: Posterior | SparsePosterior, Y: torch.Tensor, prior: Prior,
           use_variance: bool = False, n_starts: int = 1, max_iter: int = 100,
           objective_class: Callable[..., EncodeObjective] | None = None) -> torch.Tensor:
    """Checked observations Y [B, D] and prior ``(mean [B, d], var [B, d])`` or ``None`` -> MAP
    latents [B, d] (the objective: ``objective_class``, default :class:`EncodeObjective`, built on
    ``post``; arguments: :meth:`cgpdm.CGPDM.encode`)."""
    make: Callable[..., EncodeObjective] = objective_class or EncodeObjective
    B, d = Y.shape[0], params.latent_dim
    starts, candidates = warm_starts(params, data, post, Y, n_starts)  # [B, K, d], [B, k, d]
    k = candidates.shape[1]
    scorer = make(params, data, post, Y.repeat_interleave(k, 0), None if prior is None else
                             (prior[0].repeat_interleave(k, 0), prior[1].repeat_interleave(k, 0)), use_variance)
    with torch.no_grad():
        scored = scorer(candidates.reshape(B * k, d)).reshape(B, k).argmin(dim=1)
    rows = torch.arange(B, device=Y.device)
    starts = torch.cat([candidates[rows, scored][:, None], starts], dim=1)
    if prior is not None:
        starts = torch.cat([prior[0][:, None], starts], dim=1)
    K = starts.shape[1]
    repeated = None if prior is None else (prior[0].repeat_interleave(K, 0), prior[1].repeat_interleave(K, 0))
    objective = make(params, data, post, Y.repeat_interleave(K, 0), repeated, use_variance)
    X_all = batched_bfgs(objective, starts.reshape(B * K, d), max_iter=max_iter)
    with torch.no_grad():
        best = objective(X_all).reshape(B, K).argmin(dim=1)
    return X_all.reshape(B, K, d)[rows, best]


@torch.no_grad()
def warm_starts(params: ParameterSet, data: TrainingData, post: Posterior | SparsePosterior, Y: torch.Tensor,
                n_starts: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(starts [B, K, d], candidates [B, k, d])``: the starts are the linear encoding and the
    training latents whose observations are nearest to each row of ``Y`` (``W_y``-weighted),
    at most one per training sequence so that they are diverse; the candidates are the latents
    of the ``k = ENCODE_CANDIDATES`` nearest training observations overall, for
    :meth:`encode` to score with its objective (the nearest in ``Y`` need not be the best start)."""
    w = params.log_w_y.detach().exp() * data.active
    dist = torch.cdist((Y - data.Y_mean) * w, data.Yc * w)  # [B, N]
    best_per_seq = torch.stack([dist[:, s:e].argmin(dim=1) + s for s, e in data.bounds], dim=1)
    seq_dist = dist.gather(1, best_per_seq)  # [B, P]
    K = min(n_starts, seq_dist.shape[1])
    order = seq_dist.topk(K, dim=1, largest=False).indices
    linear = ((Y - data.Y_mean) @ post.linear_encoder)[:, None]  # reaches off-manifold latents
    nearest = dist.topk(min(ENCODE_CANDIDATES, dist.shape[1]), dim=1, largest=False).indices
    X_train = params.X.detach()
    return torch.cat([linear, X_train[best_per_seq.gather(1, order)]], dim=1), X_train[nearest]



class EncodeObjective:
    """Per-row negative log posterior ``−ln p(y_b | x_b) − ln N(x_b; μ_b, Σ_b)`` (constants dropped);
    ``p(y | x)`` is ``N(μ_y(x), σ_y² W_y⁻²)``, or the full predictive with ``v_y(x)`` if ``use_variance``.
    Another decoder (e.g. the sparse one) overrides ``__init__`` and :meth:`predictive`."""

    def __init__(self, params: ParameterSet, data: TrainingData, post: Posterior, Y: torch.Tensor,
                 prior: Prior, use_variance: bool = False) -> None:
        self.kernel_y = params.kernel_y
        self.L_y = post.L_y
        self.use_variance = bool(use_variance)
        active = data.active
        self.w = params.log_w_y.detach().exp()[active]
        self.Yc = (Y - data.Y_mean)[:, active]
        self.alpha = post.alpha_y[:, active]
        self.n_out = int(active.sum())
        self.prior = prior
        self.X_train = params.X.detach()
        x = self.X_train[:1]  # σ_y²: the variance of an observation given a noise-free latent map
        self.noise_var = (self.kernel_y.diag(x) - self.kernel_y.cross(x, x).diagonal())[0]

    def predictive(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """x [B', d] -> centred decoder mean of the active outputs [B', n_out] and, if ``use_variance``,
        the predictive variance ``v_y(x)`` [B'] (else None)."""
        k = self.kernel_y.cross(x, self.X_train)
        mean = k @ self.alpha
        if not self.use_variance:
            return mean, None
        return mean, (self.kernel_y.diag(x) - linalg.solve_lower(self.L_y, k.T).square().sum(0)).clamp_min(1e-300)

    def __call__(self, x: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """x [B', d] (rows ``rows`` of the batch, default all) -> objective [B']."""
        mean, v = self.predictive(x)
        Yc = self.Yc if rows is None else self.Yc[rows]
        residual = 0.5 * ((Yc - mean) * self.w).square().sum(1)
        if v is not None:
            f = residual / v + 0.5 * self.n_out * torch.log(v)
        else:
            f = residual / self.noise_var
        if self.prior is not None:
            mu, var = self.prior if rows is None else (self.prior[0][rows], self.prior[1][rows])
            f = f + 0.5 * ((x - mu).square() / var).sum(1)
        return f


def value_and_grad(f: EncodeObjective, x: torch.Tensor,
                   rows: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        value = f(x, rows)
        (grad,) = torch.autograd.grad(value.sum(), x)  # rows are independent: ∂Σf/∂x_b = ∇f_b
    return value.detach(), grad


def batched_bfgs(f: EncodeObjective, x: torch.Tensor, max_iter: int = 100, gtol: float = 1e-9,
                  ftol: float = 1e-13, max_backtracks: int = 20) -> torch.Tensor:
    """Minimise independent objectives ``f(x)[b]`` over rows ``x[b]`` [B, d] with dense BFGS per row
    (d is small) and per-row Armijo backtracking; all rows are evaluated in one batch. A row stops
    when its gradient is ≤ ``gtol·(1 + |f|)``, its objective changes by ≤ ``ftol·(1 + |f|)``, or
    its line search fails (no decrease representable)."""
    B, d = x.shape
    eye = torch.eye(d, dtype=x.dtype, device=x.device)
    H = eye.repeat(B, 1, 1)
    fx, g = value_and_grad(f, x)
    first = torch.ones(B, dtype=torch.bool, device=x.device)
    active = g.abs().amax(1) > gtol * (1.0 + fx.abs())
    for _ in range(max_iter):
        if not bool(active.any()):
            break
        rows = active.nonzero().squeeze(1)
        xa, fa, ga, Ha = x[rows], fx[rows], g[rows], H[rows]
        p = -(Ha @ ga[:, :, None]).squeeze(2)
        slope = (p * ga).sum(1)
        uphill = slope >= 0
        p = torch.where(uphill[:, None], -ga, p)
        slope = torch.where(uphill, -(ga * ga).sum(1), slope)
        # First step of a row: at most unit length in latent units (the gradient's scale is arbitrary).
        step = torch.where(first[rows], torch.clamp(1.0 / p.norm(dim=1).clamp_min(1e-300), max=1.0),
                           torch.ones_like(fa))
        accepted = torch.zeros_like(uphill)
        x_new, f_new = xa.clone(), fa.clone()
        for _ in range(max_backtracks):
            todo = (~accepted).nonzero().squeeze(1)
            trial = xa[todo] + step[todo, None] * p[todo]
            with torch.no_grad():
                f_trial = f(trial, rows[todo])
            ok = torch.isfinite(f_trial) & (f_trial <= fa[todo] + 1e-4 * step[todo] * slope[todo])
            x_new[todo[ok]], f_new[todo[ok]] = trial[ok], f_trial[ok]
            accepted[todo[ok]] = True
            if bool(accepted.all()):
                break
            step[todo[~ok]] *= 0.5
        _, g_new = value_and_grad(f, x_new, rows)
        s, y = x_new - xa, g_new - ga
        sy = (s * y).sum(1)
        good = accepted & (sy > 1e-12 * s.norm(dim=1) * y.norm(dim=1))
        # Nocedal & Wright (6.20): scale H before the first update, then the BFGS update.
        Ha = torch.where((first[rows] & good)[:, None, None],
                         (sy / (y * y).sum(1).clamp_min(1e-300))[:, None, None] * eye, Ha)
        rho = 1.0 / torch.where(good, sy, torch.ones_like(sy))
        left = eye - rho[:, None, None] * s[:, :, None] * y[:, None, :]
        H_upd = left @ Ha @ left.transpose(1, 2) + rho[:, None, None] * s[:, :, None] * s[:, None, :]
        Ha = torch.where(good[:, None, None], H_upd, Ha)
        x[rows], fx[rows], g[rows], H[rows] = x_new, f_new, g_new, Ha
        first[rows] = first[rows] & ~good
        still = accepted & (g_new.abs().amax(1) > gtol * (1.0 + f_new.abs())) & \
            ((fa - f_new).abs() > ftol * (1.0 + fa.abs()))
        active[rows] = still
    return x.detach()
