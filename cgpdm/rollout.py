"""Open-loop prediction shared by every latent dynamics model of this package.

:class:`RolloutMixin` implements :meth:`~RolloutMixin.predict` and :meth:`~RolloutMixin.rollout`
(and the validation error of ``fit``) on top of a model's one-step ``dynamics`` and its
``decode``, so that :class:`cgpdm.CGPDM` and :class:`cgpdm.baselines.PCALinear` return the
same shapes.
"""

from __future__ import annotations

import numpy as np
import torch

from cgpdm.data import ModelInputs, Sequences
from cgpdm.metrics import prediction_error
from cgpdm.validation import ArrayLike, check_bool, check_int, check_seed

__all__ = ["RolloutMixin"]


class RolloutMixin(ModelInputs):
    """Mean and sampled open-loop trajectories from a model's ``dynamics`` and ``decode``.

    A model class implements ``dynamics(x, u) -> (mean, var)`` and ``_dynamics_mean(x, u) -> mean``
    (one latent step, [B, d], [B, E] -> [B, d]), ``decode(X) -> (mean, var)`` and
    ``_decode_mean(X) -> mean`` ([n, d] -> [n, D]), and sets ``_generator``.
    """

    _generator: torch.Generator

    def dynamics(self, x: ArrayLike, u: ArrayLike | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError  # pragma: no cover - implemented by each model

    def decode(self, X: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError  # pragma: no cover - implemented by each model

    def _dynamics_mean(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError  # pragma: no cover - implemented by each model

    def _decode_mean(self, X: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError  # pragma: no cover - implemented by each model

    def predict(self, U: ArrayLike, return_var: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Open-loop mean prediction from :attr:`x0` under controls ``U``.

        Args:
            U: [T, E] controls (a [T, 0] array when E = 0).
            return_var: also return the variance of :meth:`decode` (CGPDM: ``v_y·W_y⁻²``) along
                the mean latent trajectory (latent uncertainty is not propagated; use :meth:`rollout` with
                ``n_samples`` for that).

        Returns:
            ``Y_hat`` [T + 1, D] (numpy), and ``Y_var`` [T + 1, D] if ``return_var``.
        """
        self._require_fitted()
        check_bool(return_var, "return_var")
        U_t = self._as_tensor(U, "U")
        if U_t.ndim != 2 or U_t.shape[1] != self.control_dim:
            raise ValueError(f"U must have shape [T, E={self.control_dim}], got {tuple(U_t.shape)}")
        X = self._rollout_latent(self._x0_tensor()[None], U_t[None], sample=False, generator=None)[0]
        mean, var = self.decode(X)
        if return_var:
            return mean.cpu().numpy(), var.cpu().numpy()
        return mean.cpu().numpy()

    def rollout(
        self,
        U: ArrayLike,
        x0: ArrayLike | None = None,
        n_samples: int | None = None,
        seed: int | None = None,
        return_Y: bool = True,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Batched open-loop trajectories (vectorised over the batch, one loop over time).

        Args:
            U: [B, T, E] controls.
            x0: initial latent state, [d] (shared) or [B, d]; default :attr:`x0`.
            n_samples: ``None`` for mean propagation ``x_{t+1} = μ_x(x_t, u_t)``; an int ``S``
                draws ``x_{t+1} ~ N(mean, var)`` of :meth:`dynamics` (CGPDM: ``N(μ_x, v_x·W_x⁻²)``)
                for ``S`` samples per control sequence.
            seed: seed for the samples (``None``: the model's generator, seeded at construction).
            return_Y: decode the latent trajectories (``False`` skips it: latent-only, faster).

        Returns:
            ``(X, Y)`` numpy arrays. Mean propagation: ``X`` [B, T+1, d], ``Y`` [B, T+1, D].
            Sampling: ``X`` [B, S, T+1, d], ``Y`` [B, S, T+1, D]. ``Y`` is the decoder mean at
            each latent state (no observation noise added); ``None`` if not ``return_Y``.
        """
        self._require_fitted()
        check_bool(return_Y, "return_Y")
        if seed is not None:
            check_seed(seed)
        U_t = self._as_tensor(U, "U")
        if U_t.ndim != 3 or U_t.shape[2] != self.control_dim:
            raise ValueError(f"U must have shape [B, T, E={self.control_dim}], got {tuple(U_t.shape)}")
        B, T = U_t.shape[0], U_t.shape[1]
        X0 = self._initial_states(x0, B)
        if n_samples is None:
            X = self._rollout_latent(X0, U_t, sample=False, generator=None)
            lead: tuple[int, ...] = (B,)
        else:
            check_int(n_samples, "n_samples", minimum=1)
            generator = self._generator if seed is None else \
                torch.Generator(device=self.device).manual_seed(int(seed))
            X = self._rollout_latent(X0.repeat_interleave(n_samples, 0), U_t.repeat_interleave(n_samples, 0),
                                     sample=True, generator=generator)
            lead = (B, int(n_samples))
        Y = self._decode_mean(X.reshape(-1, self.latent_dim)).reshape(*lead, T + 1, self.observation_dim) \
            if return_Y else None
        X_np = X.reshape(*lead, T + 1, self.latent_dim).cpu().numpy()
        return X_np, (Y.cpu().numpy() if Y is not None else None)

    @torch.no_grad()
    def _rollout_latent(self, X0: torch.Tensor, U: torch.Tensor, sample: bool,
                        generator: torch.Generator | None) -> torch.Tensor:
        """[M, d], [M, T, E] -> latent trajectories [M, T + 1, d] (torch)."""
        M, T = U.shape[0], U.shape[1]
        out = X0.new_empty(M, T + 1, self.latent_dim)
        out[:, 0] = X0
        x = X0
        for t in range(T):
            if sample:
                mean, var = self.dynamics(x, U[:, t])
                noise = torch.randn(mean.shape, generator=generator, dtype=self.dtype, device=self.device)
                x = mean + var.sqrt() * noise
            else:
                x = self._dynamics_mean(x, U[:, t])
            out[:, t + 1] = x
        return out

    def _validation_error(self, val: Sequences, metric: str) -> float:
        """Open-loop error on validation sequences (padded to a common horizon, one batched rollout)."""
        Y_list, U_list = val
        T = max(y.shape[0] for y in Y_list) - 1
        U = torch.zeros(len(U_list), T, self.control_dim, dtype=self.dtype, device=self.device)
        for i, u in enumerate(U_list):
            U[i, : u.shape[0] - 1] = u[:-1]
        _, Y_hat = self.rollout(U)
        assert Y_hat is not None
        true = np.concatenate([y.cpu().numpy() for y in Y_list])
        pred = np.concatenate([Y_hat[i, : y.shape[0]] for i, y in enumerate(Y_list)])
        return prediction_error(true, pred, metric)
