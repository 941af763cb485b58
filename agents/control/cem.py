"""Sampling optimisers of action sequences: the cross-entropy method (:class:`CEMOptimizer`) and its
MPPI variant (:class:`MPPIOptimizer`), as mbrl-lib's ``CEMOptimizer``: they know nothing of models
or tasks, only a cost callable.

``optimize(cost_fn, initial_mean)`` searches sequences ``U`` [H, E] (time first) inside ``bounds``:
each iteration draws ``n_samples`` of them from a Gaussian around the current mean (smooth
perturbations: standard-normal knots every ``knot_steps`` steps, linearly interpolated and rescaled
to unit variance; then clipped to the bounds), puts the clipped current mean in row 0 (so it is
always re-scored), asks ``cost_fn`` for the costs [N] of the population [N, H, E] (lower is better;
NaN ranks last), keeps the best sequence seen and refits the Gaussian: CEM to the ``n_elites``
cheapest (``momentum`` of the previous mean and std kept, std floored by 1e-4), MPPI to the
``softmax(−cost / temperature)``-weighted mean (std unchanged). Every draw comes from the
optimiser's own ``torch.Generator`` seeded with ``seed``, in a fixed order, so a seeded optimiser
gives the same result for the same costs.

:class:`agents.control.mpc.CEMPlanner` / :class:`~agents.control.mpc.MPPIPlanner` use them with the
task's cost on the model's rollouts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from cloth_gym.utils import check_real

__all__ = ["CEMOptimizer", "MPPIOptimizer", "default_elites", "mppi_weights"]

STD_FLOOR = 1e-4  # added to the refitted CEM std: the search never collapses to a point


def default_elites(n_samples: int) -> int:
    """The default elite count of a population: a tenth, at least 2 (1 below 4 samples)."""
    return max(2, int(n_samples) // 10) if n_samples >= 4 else 1


def mppi_weights(scores: torch.Tensor, temperature: float) -> torch.Tensor:
    """MPPI weights [N] of ``scores`` [N] (higher is better): ``softmax(scores / temperature)``,
    computed with the best score subtracted (no overflow); non-finite scores get weight 0.
    ValueError if no score is finite."""
    finite = torch.isfinite(scores)
    if not bool(finite.any()):
        raise ValueError("every sampled action sequence scored NaN or inf")
    z = torch.where(finite, scores, torch.full_like(scores, -float("inf")))
    return torch.softmax((z - z.max()) / temperature, dim=0)


def _count(value: Any, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


class CEMOptimizer:
    """Cross-entropy-method search over action sequences (see the module docstring).

    Args:
        n_samples: population per iteration (>= 2: the current mean and at least one sample).
        n_elites: sequences the Gaussian is refitted to (default :func:`default_elites`).
        n_iters: iterations of :meth:`optimize` (default of its ``n_iters``).
        init_std: initial sampling std, per entry of a sequence (default of its ``init_std``).
        momentum: weight of the previous Gaussian when refitting (0 = elites only), in [0, 1).
        bounds: ``(lower, upper)`` of every entry; samples and the mean are clipped to them.
        knot_steps: perturbations drawn every ``knot_steps`` steps and interpolated (1 = white noise).
        seed: seed of the optimiser's ``torch.Generator`` (None: 0).

    With one elite the refitted std is 0 (plus the 1e-4 floor): the spread of a single sample.
    """

    def __init__(self, n_samples: int, n_elites: int | None = None, n_iters: int = 4, init_std: float = 0.01,
                 momentum: float = 0.1, bounds: tuple[float, float] = (-float("inf"), float("inf")),
                 knot_steps: int = 1, seed: int | None = 0) -> None:
        self.n_samples = _count(n_samples, "n_samples", 2)
        self.n_iters = _count(n_iters, "n_iters", 1)
        self.knot_steps = _count(knot_steps, "knot_steps", 1)
        n_elites = default_elites(self.n_samples) if n_elites is None else n_elites
        if isinstance(n_elites, bool) or not isinstance(n_elites, (int, np.integer)) or \
                not (1 <= n_elites <= self.n_samples):
            raise ValueError(f"n_elites must be an integer in [1, n_samples={self.n_samples}], got {n_elites!r}")
        self.n_elites = int(n_elites)
        self.init_std = float(check_real(init_std, "init_std", "a finite std > 0", minimum=0, strict=True))
        momentum = check_real(momentum, "momentum", "a number in [0, 1)", minimum=0)
        if momentum >= 1:
            raise ValueError(f"momentum must be in [0, 1), got {momentum!r}")
        self.momentum = float(momentum)
        lower, upper = bounds
        if not (isinstance(lower, (int, float)) and isinstance(upper, (int, float)) and lower < upper):
            raise ValueError(f"bounds must be (lower, upper) numbers with lower < upper, got {bounds!r}")
        self.bounds = (float(lower), float(upper))
        self.seed = seed
        self.generator = torch.Generator().manual_seed(0 if seed is None else int(seed))

    def settings(self) -> dict[str, Any]:
        """The constructor arguments of this optimiser (a fresh generator from them replays its draws)."""
        return {"n_samples": self.n_samples, "n_elites": self.n_elites, "n_iters": self.n_iters,
                "init_std": self.init_std, "momentum": self.momentum, "bounds": self.bounds,
                "knot_steps": self.knot_steps, "seed": self.seed}

    def optimize(self, cost_fn: Callable[[torch.Tensor], torch.Tensor], initial_mean: torch.Tensor,
                 n_iters: int | None = None, init_std: float | None = None) -> torch.Tensor:
        """The cheapest sequence [H, E] (float64) that ``cost_fn`` (population [N, H, E] -> costs [N],
        lower is better) was shown, starting the search at ``initial_mean`` [H, E] (float64; not
        modified) with ``n_iters`` iterations and sampling std ``init_std`` (defaults: the
        optimiser's). Without a finite cost, the clipped initial mean."""
        n_iters = self.n_iters if n_iters is None else _count(n_iters, "n_iters", 1)
        std0 = self.init_std if init_std is None else float(init_std)
        lower, upper = self.bounds
        mu = initial_mean
        H, E = mu.shape
        std = torch.full((H, E), std0, dtype=torch.float64)
        best_U, best_score = mu.clamp(lower, upper), -float("inf")
        for _ in range(n_iters):
            noise = self.sample_noise(H, E)
            U = (mu + std * noise).clamp(lower, upper)
            U[0] = mu.clamp(lower, upper)  # always re-score the current mean
            scores = -cost_fn(U)
            scores = torch.where(torch.isnan(scores), torch.full_like(scores, -float("inf")), scores)
            top = int(scores.argmax())
            if float(scores[top]) > best_score:
                best_score, best_U = float(scores[top]), U[top].clone()
            mu, std = self.update(U, scores, mu, std)
        return best_U

    def update(self, U: torch.Tensor, scores: torch.Tensor, mu: torch.Tensor, std: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """CEM refit of the sampling Gaussian (mean [H, E], std [H, E]) to the ``n_elites`` best of
        ``U`` [N, H, E] by ``scores`` [N] (higher is better, i.e. −cost; NaN scores are ranked last)."""
        scores = torch.where(torch.isnan(scores), torch.full_like(scores, -float("inf")), scores)
        elites = U[scores.topk(self.n_elites).indices]
        spread = elites.std(0) if self.n_elites > 1 else torch.zeros_like(std)
        mu = self.momentum * mu + (1 - self.momentum) * elites.mean(0)
        std = self.momentum * std + (1 - self.momentum) * spread + STD_FLOOR
        return mu, std

    def sample_noise(self, H: int, E: int) -> torch.Tensor:
        """[n_samples, H, E] standard-normal perturbations, drawn at knots every ``knot_steps`` steps
        and linearly interpolated (rescaled to unit variance)."""
        n_knots = H // self.knot_steps + 2
        knots = torch.randn((self.n_samples, n_knots, E), generator=self.generator, dtype=torch.float64)
        pos = torch.arange(H, dtype=torch.float64) / self.knot_steps
        lo = pos.floor().long()
        w = (pos - lo)[None, :, None]
        noise = knots[:, lo] * (1 - w) + knots[:, lo + 1] * w
        return noise / torch.sqrt((1 - w) ** 2 + w**2)


class MPPIOptimizer(CEMOptimizer):
    """:class:`CEMOptimizer` with the MPPI update: each iteration's new mean is the
    :func:`mppi_weights`-weighted mean of the population (blended with ``momentum``); the sampling
    std stays the initial one. ``n_elites`` is unused.

    Args:
        temperature: softmax temperature, in cost units; smaller concentrates the weight on the
            cheapest sequences. Other arguments: as :class:`CEMOptimizer`.
    """

    def __init__(self, temperature: float = 0.05, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.temperature = float(check_real(temperature, "temperature", "a finite temperature > 0 (score units)",
                                            minimum=0, strict=True))

    def settings(self) -> dict[str, Any]:
        return {**super().settings(), "temperature": self.temperature}

    def update(self, U: torch.Tensor, scores: torch.Tensor, mu: torch.Tensor, std: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
        w = mppi_weights(scores, self.temperature)
        mu = self.momentum * mu + (1 - self.momentum) * torch.einsum("n,nhe->he", w, U)
        return mu, std
