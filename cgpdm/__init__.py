"""Controlled Gaussian Process Dynamical Model (CGPDM) in PyTorch.

Amadio et al., "Controlled Gaussian Process Dynamical Models with Application to Robotic
Cloth Manipulation" (the paper, Sec. 2.2–2.3). ``from cgpdm import CGPDM``.

Glossary (symbols, shapes; rows are time steps, sequences concatenated)
------------------------------------------------------------------------
============  =====================  ===========================================================
symbol        shape                  meaning
============  =====================  ===========================================================
P             —                      number of training sequences, p = 1 … P
N_p, N        —                      length of sequence p; N = Σ N_p
D             —                      observation dimension (cloth: 3 × number of mesh nodes)
d             —                      latent dimension (``latent_dim``)
E             —                      control dimension (E = 0: plain GPDM, ``Us=None``)
Y             [N, D]                 observations, centred by ``Y_mean`` [D] inside the GPs
X             [N, d]                 latent states (init: PCA of Y; optimised jointly unless
                                     ``fit(optimise_latents=False)``, the naive default)
U             [N, E]                 controls; row t of sequence p drives x_t → x_{t+1}
Δ             [N − P, d]             latent steps x_{t+1} − x_t, never across sequences
X̃             [N − P, d + E]         dynamics inputs x̃_t = [x_t; u_t] for the same t as Δ
W_y           diag(w_y), w_y [D]     per-output scales: output j has variance k_y / w_{y,j}²
W_x           diag(w_x), w_x [d]     per-latent scales (advanced: trained; naive: I)
K_y           [N, N]                 k_y(X, X), noise on the diagonal
K_x           [N − P, N − P]         k_x(X̃, X̃), noise on the diagonal
Λ_y⁻¹         diag(λ_y⁻²), λ_y [d]   ARD lengthscales of k_y (the paper's "λ_{y,D}" is a typo
                                     for d: one lengthscale per latent dimension)
Λ_x⁻¹         diag(λ_x⁻²), λ_x [d+E] ARD lengthscales of k_x
Φ             diag(φ²), φ [d+E+1]    linear-kernel weights over [x̃; 1] (last: bias)
σ_y, σ_x      scalars                noise standard deviations (advanced)
β₁, β₂        scalars                naive k_y: SE precision, noise precision
α₁ … α₄       scalars                naive k_x: SE amplitude, SE precision, linear variance,
                                     noise precision
λ (balance)   scalar                 objective L_y + λ·L_x; "auto" = D/d
r, s          scalars                optional dynamics noise floor σ_x² ≥ r·s (naive: α₄⁻¹ ≥ r·s),
                                     ``dynamics_noise_floor = r``; s = geometric mean over j of
                                     mean_t (Δ_tj w_x,j)², the whitened step second moment
B, T          —                      batch size and horizon of a rollout (T controls, T+1 states)
============  =====================  ===========================================================

Kernels (δ = Kronecker delta of training indices; see :mod:`cgpdm.kernels`)
--------------------------------------------------------------------------
* naive:    k_y′ = exp(−β₁/2 ‖x − x′‖²) + β₂⁻¹ δ;
            k_x′ = α₁ exp(−α₂/2 ‖x̃ − x̃′‖²) + α₃ x̃ᵀx̃′ + α₄⁻¹ δ;   W_x = I.
* advanced: k_y = exp(−‖x − x′‖²_{Λ_y⁻¹}) + σ_y² δ;
            k_x = exp(−‖x̃ − x̃′‖²_{Λ_x⁻¹}) + [x̃ᵀ, 1] Φ [x̃′ᵀ, 1]ᵀ + σ_x² δ;   W_x trained.
  The ARD lengthscale follows the paper (no ½): exp(−Σ (Δ_i/λ_i)²), i.e. λ = √2·ℓ for
  the usual exp(−r²/2ℓ²).

Trainable hyperparameters: advanced θ_y = [w_y (D), λ_y (d), σ_y] (D + d + 1),
θ_x = [w_x (d), λ_x (d+E), φ (d+E+1), σ_x]; naive θ_y = [w_y (D), β₁, β₂] (D + 2),
θ_x = [α₁, α₂, α₃, α₄] (4). The paper lists λ_{x,1…d} in θ_x but defines d + E of them;
the count here is d + E. All are stored as logarithms.

Objective (exactly the paper's equations, plus the balance λ)
--------------------------------------------------------------
L_y = D/2 ln|K_y| + ½ tr(K_y⁻¹ Y W_y² Yᵀ) − N ln|W_y|
L_x = d/2 ln|K_x| + ½ tr(K_x⁻¹ Δ W_x² Δᵀ) − (N − P) ln|W_x|
L   = L_y + λ L_x, minimised over X and all hyperparameters with L-BFGS (strong Wolfe).
The authors' public code subtracts 2N·Σ ln w instead of N·ln|W| = N·Σ ln w; this library
follows the equations. The option ``dynamics_noise_floor = r`` reparameterises the dynamics
noise as σ_x² = r·s(X, W_x) + exp(raw) (naive: α₄⁻¹ likewise, W_x = I), a lower bound that
stops the dynamics GP from interpolating its training transitions; L_y, L_x keep the
equations above at that σ_x² and L has no extra term. Default ``"auto"``: no floor for
either structure; ``None`` is the paper's model. The paper's exact fit is
``balance=1.0, dynamics_noise_floor=None``. Output columns that are constant in the training
data (e.g. a held cloth corner that never moves along one axis) carry no likelihood: they are
excluded from L_y (D counts the others) and predicted exactly at their constant value, variance 0.

Prediction
----------
decode:   y* ~ N(μ_y(x*), v_y(x*) W_y⁻²),  μ_y = Y_mean + Yᵀ K_y⁻¹ k_y,
          v_y = k_y(x*, x*) − k_yᵀ K_y⁻¹ k_y, with k_y(x*, x*) including the noise σ_y².
dynamics: x*⁺ ~ N(x* + Δᵀ K_x⁻¹ k_x, v_x(x̃*) W_x⁻²), v_x likewise including σ_x².
Cross-covariances k_y, k_x contain no noise term.
rollout:  mean propagation x_{t+1} = μ_x(x_t, u_t), or samples x_{t+1} ~ N(μ_x, v_x W_x⁻²).
encode:   argmin_x ½‖(y − μ_y(x)) W_y‖²/σ_y² (+ optional Gaussian prior on x), batched BFGS.

Baseline
--------
``PCALinear(latent_dim)`` (:mod:`cgpdm.baselines`): the same API, latents the PCA scores
x = Vᵀ(y − Y_mean), dynamics Δ = A x + B u + c by least squares, variances the regression and
reconstruction residuals; a yardstick every study can swap in for ``CGPDM``.

Scaling past ~20 sequences
--------------------------
``SparseCGPDM(latent_dim, ..., inducing=M)`` (:mod:`cgpdm.sparse`): the same model and API with
each Gaussian term of L_y, L_x replaced by its Titsias variational bound on M inducing inputs
(k-means++ rows of X and X̃, tied to them or learned), O(N M²) per evaluation; the predictive is
the variational (DTC) one. Equations: :mod:`cgpdm.variational`. ``CGPDM`` stays exact.

Modules (a one-way stack: each layer imports only the layers above it in this list)
-------
1. primitives: ``linalg`` (Cholesky only), ``kernels``, ``pca``, ``metrics``, ``serialization``
   (file format), ``benchmarks`` (the synthetic pendulum systems), ``protocol`` (the model contract),
   ``presets`` (named fit configurations: ``fit(..., preset="reference")``, the authors' training);
2. ``validation``: argument checks shared by all models;
3. ``data``: ``TrainingData`` (prepared once per fit) and the array checks of every model;
4. ``parameters``: ``GPDMParameters``, the ``nn.Module`` of X, ln w_y, ln w_x and both kernels;
5. ``objective`` (L_y, L_x), ``posterior`` (the predictive cache and equations) and
   ``variational`` (their sparse counterparts: the Titsias bound and predictive);
6. ``fitting`` (``FitOptions``, L-BFGS loop, early stopping), ``inference`` (encode), ``rollout``
   (predict/rollout shared by all models);
7. ``persistence``: save/load helpers, the model-class registry and ``load_model``;
8. ``model`` (``CGPDM``), ``baselines`` (``PCALinear``) and ``sparse`` (``SparseCGPDM``): thin
   classes over the layers above.

Usage
-----
>>> model = CGPDM(latent_dim=3, structure="advanced", seed=0).fit(Ys, Us)   # doctest: +SKIP
>>> Y_hat = model.predict(U)                       # [T, E] -> [T + 1, D]   # doctest: +SKIP
>>> X, Y = model.rollout(U_batch)                  # [B, T, E] -> [B, T+1, d], [B, T+1, D]  # doctest: +SKIP
>>> baseline = PCALinear(latent_dim=3).fit(Ys, Us)  # same API, closed form   # doctest: +SKIP
>>> same = load_model("model.cgpdm")               # a CGPDM or PCALinear file # doctest: +SKIP
"""

from __future__ import annotations

from cgpdm._version import __version__
from cgpdm.baselines import PCALinear
from cgpdm.kernels import Kernel, Linear, Scale, SquaredExponential, Sum, WhiteNoise
from cgpdm.linalg import CholeskyError
from cgpdm.metrics import mean_node_distance, prediction_error, rmse
from cgpdm.model import CGPDM
from cgpdm.persistence import load_model
from cgpdm.presets import PRESETS, Preset
from cgpdm.protocol import LatentDynamicsModel
from cgpdm.sparse import SparseCGPDM

__all__ = [
    "CGPDM",
    "CholeskyError",
    "Kernel",
    "LatentDynamicsModel",
    "Linear",
    "PCALinear",
    "PRESETS",
    "Preset",
    "Scale",
    "SparseCGPDM",
    "SquaredExponential",
    "Sum",
    "WhiteNoise",
    "__version__",
    "load_model",
    "mean_node_distance",
    "prediction_error",
    "rmse",
]
