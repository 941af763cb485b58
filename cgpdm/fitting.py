"""Fitting by L-BFGS (strong Wolfe): the validated options of ``fit`` (:class:`FitOptions`, the one
place that declares them), the objective closure that reuses repeated evaluations, the
iteration loop (:func:`optimise`) and best-of-validation early stopping (:class:`EarlyStopping`).

The loop knows nothing about the model: it gets a :class:`Problem` (the parameter module, the
latents to freeze during a warm-up, the objective, and hooks to refresh predictions and measure
validation error) and records into a :class:`FitHistory`.
"""

from __future__ import annotations

import math
import numbers
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from cgpdm import linalg
from cgpdm.presets import Preset, resolve_preset
from cgpdm.validation import VALIDATION_METRICS, check_bool, check_int

__all__ = ["AUTO_OPTIMISE_LATENTS", "EarlyStopping", "FitHistory", "FitOptions", "Problem", "make_cached_closure",
           "make_lbfgs", "optimise"]

#: ``fit(optimise_latents="auto")`` per structure: naive keeps X at its PCA initialisation,
#: advanced optimises X jointly with the hyperparameters (the paper).
AUTO_OPTIMISE_LATENTS: dict[str, bool] = {"naive": False, "advanced": True}

State = dict[str, torch.Tensor]


@dataclass(frozen=True)
class FitOptions:
    """The keyword options of every model's ``fit`` (validated on construction).

    Attributes:
        max_iter: optimiser steps, each of up to ``step_iterations`` L-BFGS iterations (by
            default one, so ``max_iter`` counts L-BFGS iterations; 0: initialise only).
        tol: stop when the relative objective decrease of a step is ≤ ``tol``
            (relative to ``max(|L_before|, |L_after|, 1)``); ``None``: never (run all
            ``max_iter`` steps, as the reference implementation's training loop does).
        validation: optional ``(Ys_val, Us_val)``; every ``validation_every`` iterations, and
            after the last one, the open-loop prediction error (``validation_metric``, see
            :func:`cgpdm.metrics.prediction_error`) from ``x0`` is recorded in
            ``validation_history`` as ``(iteration, error)`` and the parameters of the best check
            are restored at the end.
        validation_every: iterations between validation checks (≥ 1).
        validation_metric: ``"auto"``, ``"rmse"`` or ``"node_distance"``.
        patience: with ``validation``, stop after this many checks without improvement
            (``None``: run to ``max_iter``/``tol`` and keep the best).
        callback: ``callback(iteration, model)`` after each iteration (predictions are current).
        progress: show a tqdm bar of the iterations (only when stderr is a terminal).
        history_size: L-BFGS memory (≥ 1).
        lr: L-BFGS initial step (torch's ``lr``; the strong-Wolfe search may extrapolate from it).
        step_iterations: L-BFGS iterations per optimiser step (torch's ``max_iter``; the memory
            carries over between steps).
        max_eval: objective evaluations allowed per step (torch's ``max_eval``).
        tolerance_grad, tolerance_change: torch's in-step stopping tests (a step ends early when
            the largest gradient entry or the change of parameters/objective is below them);
            they matter only with ``step_iterations > 1``.
        preset: ``None``, a name of :data:`cgpdm.presets.PRESETS` (``"default"``, ``"reference"``)
            or a :class:`cgpdm.presets.Preset`: a named fit configuration. Its optimiser options
            (:attr:`cgpdm.presets.Preset.fit`) are the defaults of this fit (options given
            alongside it override them, see :meth:`from_kwargs`); its model settings
            (initialisation, noise floors, balance) are applied by the model's ``fit``.
        optimise_latents: ``True``: minimise over X and all hyperparameters jointly (the paper);
            ``False``: keep X at its PCA initialisation (hyperparameters only, same objective);
            ``"auto"``: :data:`AUTO_OPTIMISE_LATENTS` of the structure (``True`` when
            ``latent_warmup > 0``).
        latent_warmup: the first ``latent_warmup`` of the ``max_iter`` iterations keep X fixed;
            then L-BFGS restarts (fresh memory) over all parameters (also when the warm-up
            converges early). Ignored with ``optimise_latents=False``; 0: no warm-up.
    """

    max_iter: int = 200
    tol: float | None = 1e-9
    validation: Any = None
    validation_every: int = 10
    validation_metric: str = "auto"
    patience: int | None = None
    callback: Callable[[int, Any], Any] | None = None
    progress: bool = True
    history_size: int = 100
    optimise_latents: bool | str = "auto"
    latent_warmup: int = 0
    lr: float = 1.0
    step_iterations: int = 1
    max_eval: int = 25
    tolerance_grad: float = 0.0
    tolerance_change: float = 0.0
    preset: Any = None

    @classmethod
    def from_kwargs(cls, options: Mapping[str, Any]) -> FitOptions:
        """``FitOptions(**options)``, with a TypeError naming any unknown option. With a
        ``preset``, its :attr:`~cgpdm.presets.Preset.fit` options come first and ``options``
        override them."""
        unknown = sorted(set(options) - {f.name for f in fields(cls)})
        if unknown:
            raise TypeError(f"fit() got unknown option(s) {unknown}; known: {[f.name for f in fields(cls)]}")
        if options.get("preset") is not None:
            options = {**resolve_preset(options["preset"]).fit, **options}
        return cls(**options)

    @property
    def resolved_preset(self) -> Preset | None:
        """The :class:`~cgpdm.presets.Preset` of :attr:`preset` (``None`` without one)."""
        if self.preset is None:
            return None
        return resolve_preset(self.preset)

    def __post_init__(self) -> None:
        check_int(self.max_iter, "max_iter", minimum=0)
        tol = self.tol
        if tol is not None and (isinstance(tol, bool) or not isinstance(tol, numbers.Real)
                                or not (math.isfinite(tol) and tol >= 0)):
            raise ValueError(f"tol must be None or a non-negative finite float, got {tol!r}")
        for name in ("lr", "tolerance_grad", "tolerance_change"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
                    or value < 0 or (name == "lr" and value == 0):
                raise ValueError(f"{name} must be a {'positive' if name == 'lr' else 'non-negative'} finite float, "
                                 f"got {value!r}")
        check_int(self.step_iterations, "step_iterations", minimum=1)
        check_int(self.max_eval, "max_eval", minimum=1)
        self.resolved_preset  # noqa: B018 - validates the preset (ValueError naming the allowed ones)
        check_int(self.validation_every, "validation_every", minimum=1)
        if not (isinstance(self.optimise_latents, (bool, np.bool_)) or self.optimise_latents == "auto"):
            raise TypeError(f"optimise_latents must be a bool or 'auto', got {self.optimise_latents!r}")
        check_int(self.latent_warmup, "latent_warmup", minimum=0)
        check_int(self.history_size, "history_size", minimum=1)
        if self.patience is not None:
            check_int(self.patience, "patience", minimum=1)
        check_bool(self.progress, "progress")
        if self.callback is not None and not callable(self.callback):
            raise TypeError(f"callback must be callable or None, got {self.callback!r}")
        if self.validation_metric not in VALIDATION_METRICS:
            raise ValueError(f"validation_metric must be one of {VALIDATION_METRICS}, "
                             f"got {self.validation_metric!r}")

    def frozen_iterations(self, structure: str) -> int:
        """How many of the first iterations keep X fixed (``max_iter``: all of them)."""
        optimise_latents = self.optimise_latents
        if optimise_latents == "auto":
            optimise_latents = self.latent_warmup > 0 or AUTO_OPTIMISE_LATENTS[structure]
        return self.max_iter if not optimise_latents else min(int(self.latent_warmup), self.max_iter)


@dataclass
class FitHistory:
    """What a fit records.

    Attributes:
        loss: the objective before the first iteration and after each one, so
            ``len(loss) = iterations + 1`` (empty without iterations).
        validation: ``(iteration, error)`` per validation check.
        n_evaluations: objective evaluations (with gradient), line-search trials included.
        lbfgs_iterations: L-BFGS iterations run over all steps (torch's ``n_iter``; equal to
            :attr:`iterations` with one iteration per step, the default).
    """

    loss: list[float] = field(default_factory=list)
    validation: list[tuple[int, float]] = field(default_factory=list)
    n_evaluations: int = 0
    lbfgs_iterations: int = 0

    @property
    def iterations(self) -> int:
        """Optimiser steps run: ``len(loss) − 1`` (0 before any); one L-BFGS iteration each by default."""
        return max(len(self.loss) - 1, 0)


@dataclass(frozen=True)
class Problem:
    """What :func:`optimise` needs from a model.

    Attributes:
        module: owns every trainable parameter (``state_dict`` saves/restores the best ones).
        latents: the parameter kept fixed while latents are frozen (X).
        loss: the objective to minimise (scalar tensor; may raise
            :class:`cgpdm.linalg.CholeskyError`).
        refresh: recompute the model's predictive cache from the current parameters.
        validation_error: the open-loop validation error at the refreshed parameters, or ``None``.
        callback: ``callback(iteration)`` after each iteration, or ``None``.
    """

    module: nn.Module
    latents: nn.Parameter
    loss: Callable[[], torch.Tensor]
    refresh: Callable[[], None]
    validation_error: Callable[[], float] | None = None
    callback: Callable[[int], object] | None = None


class EarlyStopping:
    """Best-of validation checks: keeps the parameters of the lowest error and counts the checks
    since it last improved (``patience``: how many are allowed, ``None``: any number)."""

    def __init__(self, patience: int | None) -> None:
        self.patience = patience
        self.best_error = math.inf
        self.best_state: State | None = None
        self.checks_without_gain = 0

    def record(self, error: float, state: Callable[[], State]) -> None:
        """One check with ``error``; ``state()`` is called to snapshot the parameters if it is the best."""
        if error < self.best_error:
            self.best_error, self.best_state = error, state()
            self.checks_without_gain = 0
        else:
            self.checks_without_gain += 1

    def record_final(self, error: float) -> None:
        """The check after the last iteration: if it is the best, the final parameters are kept."""
        if error < self.best_error:
            self.best_error, self.best_state = error, None

    @property
    def should_stop(self) -> bool:
        return self.patience is not None and self.checks_without_gain >= self.patience


def converged(previous: float, current: float, tol: float | None) -> bool:
    """The relative decrease of one step is ≤ ``tol`` (never with ``tol=None``)."""
    if tol is None:
        return False
    return previous - current <= tol * max(abs(previous), abs(current), 1.0)


def make_lbfgs(problem: Problem, history: FitHistory, options: FitOptions,
               latents: bool) -> tuple[torch.optim.LBFGS, Callable[[], torch.Tensor]]:
    """A fresh L-BFGS (strong Wolfe; ``lr``, ``step_iterations``, ``max_eval``, ``history_size``
    and the tolerances of ``options``) and its objective closure over all parameters
    (``latents``) or all but X."""
    problem.latents.requires_grad_(latents)  # frozen X: no gradient is computed for it either
    params = [p for p in problem.module.parameters() if p.requires_grad]
    optimizer = torch.optim.LBFGS(params, lr=options.lr, max_iter=options.step_iterations,
                                  max_eval=options.max_eval, history_size=options.history_size,
                                  tolerance_grad=options.tolerance_grad, tolerance_change=options.tolerance_change,
                                  line_search_fn="strong_wolfe")
    return optimizer, make_cached_closure(problem.loss, params, history)


def _lbfgs_iterations(optimizer: torch.optim.LBFGS) -> int:
    """torch's cumulative iteration count of ``optimizer`` (0 before its first step)."""
    params = [p for group in optimizer.param_groups for p in group["params"]]
    return int(optimizer.state[params[0]].get("n_iter", 0)) if params else 0


def _show_progress(progress: bool) -> bool:
    stream = sys.stderr
    return bool(progress) and stream is not None and hasattr(stream, "isatty") and stream.isatty()


def optimise(problem: Problem, options: FitOptions, history: FitHistory, frozen_iterations: int = 0,
             desc: str = "fit") -> None:
    """Run up to ``options.max_iter`` L-BFGS steps on ``problem`` (the first
    ``frozen_iterations`` with the latents fixed), recording into ``history``: stops when
    :func:`converged` (a converged warm-up goes on with the joint phase) or when
    :class:`EarlyStopping` says so, and restores the best validated parameters."""
    max_iter, check_every = options.max_iter, options.validation_every
    optimizer, closure = make_lbfgs(problem, history, options, latents=frozen_iterations == 0)
    stopping = EarlyStopping(options.patience)
    previous = float(closure())
    history.loss.append(previous)
    bar = tqdm(total=max_iter, desc=desc, unit="it", disable=not _show_progress(options.progress), leave=False)
    try:
        for iteration in range(1, max_iter + 1):
            if iteration == frozen_iterations + 1 and frozen_iterations > 0:  # warm-up over
                optimizer, closure = make_lbfgs(problem, history, options, latents=True)
            before = _lbfgs_iterations(optimizer)
            optimizer.step(closure)
            history.lbfgs_iterations += _lbfgs_iterations(optimizer) - before
            current = float(closure())
            history.loss.append(current)
            bar.update(1)
            bar.set_postfix(loss=f"{current:.6g}")
            check = problem.validation_error is not None and iteration % check_every == 0
            if problem.callback is not None or check:
                problem.refresh()
            if check:
                assert problem.validation_error is not None
                error = problem.validation_error()
                history.validation.append((iteration, error))
                stopping.record(error, lambda: {k: v.detach().clone() for k, v in problem.module.state_dict().items()})
            if problem.callback is not None:
                problem.callback(iteration)
            done = converged(previous, current, options.tol)
            previous = current
            if done and iteration <= frozen_iterations < max_iter:
                done = False  # the warm-up converged: go on with the joint phase
                frozen_iterations = iteration
            if done or stopping.should_stop:
                break
    finally:
        bar.close()
    if problem.validation_error is not None:
        _final_check(problem, history, stopping)


def _final_check(problem: Problem, history: FitHistory, stopping: EarlyStopping) -> None:
    """Validate after the last iteration (unless just done) and restore the best parameters."""
    assert problem.validation_error is not None
    last_iteration = len(history.loss) - 1
    if not history.validation or history.validation[-1][0] != last_iteration:
        problem.refresh()
        error = problem.validation_error()
        history.validation.append((last_iteration, error))
        stopping.record_final(error)
    if stopping.best_state is not None:
        problem.module.load_state_dict(stopping.best_state)


def make_cached_closure(loss: Callable[[], torch.Tensor], params: list[nn.Parameter],
                        history: FitHistory) -> Callable[[], torch.Tensor]:
    """Objective closure that reuses the last evaluation when the parameters have not moved
    (L-BFGS re-evaluates the accepted line-search point at the start of each step); counts
    evaluations in ``history.n_evaluations``. A line-search trial whose kernel matrix cannot be
    factorised reports a much worse finite value (zero gradient), so the search backtracks."""
    cache: dict[str, Any] = {}

    def closure() -> torch.Tensor:
        key = [p.detach() for p in params]
        if cache and all(torch.equal(a, b) for a, b in zip(key, cache["params"])):
            for p, g in zip(params, cache["grads"]):
                p.grad = g.clone()
            cached: torch.Tensor = cache["loss"]
            return cached
        for p in params:
            p.grad = None
        history.n_evaluations += 1
        try:
            value = loss()
        except linalg.CholeskyError:
            if not cache:
                raise  # the starting point itself is invalid
            # torch's cubic interpolation breaks on inf: a large finite value instead.
            for p in params:
                p.grad = torch.zeros_like(p)
            last: torch.Tensor = cache["loss"]
            return last + 1e3 * (1.0 + last.abs())
        value.backward()
        cache.update(params=[k.clone() for k in key], grads=[_grad(p) for p in params], loss=value.detach())
        return value.detach()

    return closure


def _grad(p: nn.Parameter) -> torch.Tensor:
    assert p.grad is not None
    return p.grad.clone()
