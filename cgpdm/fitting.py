"""Fitting a :class:`cgpdm.CGPDM`: the L-BFGS loop over ``L_y + λ·L_x`` (strong-Wolfe line
search), a cached objective closure, validation checks with early stopping, and the optional
frozen-latent warm-up. The objective itself is :mod:`cgpdm.objective`; predictions
(:func:`cgpdm.prediction.refresh_cache`) are refreshed whenever a check or callback needs them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import torch
from torch import nn
from tqdm.auto import tqdm

from cgpdm import linalg
from cgpdm.objective import initialise
from cgpdm.prediction import refresh_cache
from cgpdm.validation import ArrayLike, check_fit_options

if TYPE_CHECKING:
    from cgpdm.model import CGPDM

__all__ = ["AUTO_OPTIMISE_LATENTS", "fit", "make_cached_closure", "make_lbfgs", "optimise"]

# fit(optimise_latents="auto"): chosen on PyBullet cloth, the lifted and the D = 60 pendulum (fit docstring).
AUTO_OPTIMISE_LATENTS: dict[str, bool] = {"naive": False, "advanced": True}


def fit(
    model: CGPDM,
    Ys: Sequence[ArrayLike],
    Us: Sequence[ArrayLike] | None = None,
    *,
    max_iter: int = 200,
    tol: float = 1e-9,
    validation: tuple[Sequence[ArrayLike], Sequence[ArrayLike] | None] | None = None,
    validation_every: int = 10,
    validation_metric: str = "auto",
    patience: int | None = None,
    callback: Callable[[int, CGPDM], Any] | None = None,
    progress: bool = True,
    history_size: int = 100,
    optimise_latents: bool | str = "auto",
    latent_warmup: int = 0,
) -> CGPDM:
    """:meth:`cgpdm.CGPDM.fit` (arguments documented there): PCA initialisation, then L-BFGS."""
    check_fit_options(max_iter, tol, validation_every, optimise_latents, latent_warmup, history_size, patience,
                      progress, callback, validation_metric)
    data = model._prepare_training_data(Ys, Us)
    val = model._prepare_validation(validation, data)
    initialise(model, data)
    model.loss_history = []
    model.validation_history = []
    model.n_loss_evaluations = 0
    refresh_cache(model)
    if max_iter > 0:
        if optimise_latents == "auto":
            optimise_latents = latent_warmup > 0 or AUTO_OPTIMISE_LATENTS[model.structure]
        frozen_iterations = max_iter if not optimise_latents else min(int(latent_warmup), max_iter)
        try:
            optimise(model, max_iter, tol, val, validation_every, validation_metric, patience, callback,
                     progress, history_size, frozen_iterations)
        finally:
            model.X.requires_grad_(True)
    refresh_cache(model)
    return model


def make_lbfgs(model: CGPDM, history_size: int, latents: bool) -> tuple[torch.optim.LBFGS, Callable[[], torch.Tensor]]:
    """A fresh L-BFGS and its objective closure over all parameters (``latents``) or all but ``X``."""
    model.X.requires_grad_(latents)  # frozen X: no gradient is computed for it either
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.LBFGS(params, lr=1.0, max_iter=1, max_eval=25, history_size=history_size,
                                  tolerance_grad=0.0, tolerance_change=0.0, line_search_fn="strong_wolfe")
    return optimizer, make_cached_closure(model, params)


def optimise(model: CGPDM, max_iter: int, tol: float, val, validation_every: int, metric: str,
             patience: int | None, callback, progress: bool, history_size: int,
             frozen_iterations: int = 0) -> None:
    """L-BFGS iterations with convergence test, validation checks (best parameters restored),
    early stopping and the optional frozen-latent warm-up of the first ``frozen_iterations``."""
    optimizer, closure = make_lbfgs(model, history_size, latents=frozen_iterations == 0)
    best = (math.inf, None)
    checks_without_gain = 0
    previous = float(closure())
    model.loss_history.append(previous)
    bar = tqdm(total=max_iter, desc=f"CGPDM fit ({model.structure})", disable=not progress, leave=False)
    try:
        for iteration in range(1, max_iter + 1):
            if iteration == frozen_iterations + 1 and frozen_iterations > 0:
                optimizer, closure = make_lbfgs(model, history_size, latents=True)  # warm-up over
            optimizer.step(closure)
            current = float(closure())
            model.loss_history.append(current)
            bar.update(1)
            bar.set_postfix(loss=f"{current:.6g}")
            if callback is not None or (val is not None and iteration % validation_every == 0):
                refresh_cache(model)
            if val is not None and iteration % validation_every == 0:
                error = model._validation_error(val, metric)
                model.validation_history.append((iteration, error))
                if error < best[0]:
                    best = (error, {k: v.detach().clone() for k, v in model.state_dict().items()})
                    checks_without_gain = 0
                else:
                    checks_without_gain += 1
            if callback is not None:
                callback(iteration, model)
            converged = previous - current <= tol * max(abs(previous), abs(current), 1.0)
            previous = current
            if converged and iteration <= frozen_iterations < max_iter:
                converged = False  # the warm-up converged: go on with the joint phase
                frozen_iterations = iteration
            if converged or (patience is not None and checks_without_gain >= patience):
                break
    finally:
        bar.close()
    if val is not None:
        last_iteration = len(model.loss_history) - 1
        if not model.validation_history or model.validation_history[-1][0] != last_iteration:
            refresh_cache(model)
            error = model._validation_error(val, metric)
            model.validation_history.append((last_iteration, error))
            if error < best[0]:
                best = (error, None)  # the final parameters are the best: keep them
        if best[1] is not None:
            model.load_state_dict(best[1])


def make_cached_closure(model: CGPDM, params: list[nn.Parameter]) -> Callable[[], torch.Tensor]:
    """Objective closure that reuses the last evaluation when the parameters have not moved
    (L-BFGS re-evaluates the accepted line-search point at the start of each step)."""
    cache: dict[str, Any] = {}

    def closure() -> torch.Tensor:
        key = [p.detach() for p in params]
        if cache and all(torch.equal(a, b) for a, b in zip(key, cache["params"])):
            for p, g in zip(params, cache["grads"]):
                p.grad = g.clone()
            return cache["loss"]
        for p in params:
            p.grad = None
        model.n_loss_evaluations += 1
        try:
            L_y, L_x = model.loss_terms()
        except linalg.CholeskyError:
            if not cache:
                raise  # the starting point itself is invalid
            # A line-search trial so far out that a kernel matrix is numerically singular:
            # report a much worse (finite: torch's cubic interpolation breaks on inf) value so
            # that the strong-Wolfe search backtracks.
            for p in params:
                p.grad = torch.zeros_like(p)
            last = cache["loss"]
            return last + 1e3 * (1.0 + last.abs())
        loss = L_y + model.balance_value * L_x
        loss.backward()
        cache.update(params=[k.clone() for k in key], grads=[p.grad.clone() for p in params],
                     loss=loss.detach())
        return loss.detach()

    return closure
