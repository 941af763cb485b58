"""Named fit configurations of :class:`cgpdm.CGPDM`: ``model.fit(Ys, Us, preset="reference")``.

A :class:`Preset` bundles the optimiser options of a fit (:attr:`Preset.fit`, defaults of
:class:`cgpdm.fitting.FitOptions` that options given alongside the preset override) with the
model settings a fit applies: the initialisation of the latents and hyperparameters
(:data:`INITS`), absolute noise floors on both GPs and the balance ``λ``.

:data:`PRESETS`:

* ``"default"``: this library's defaults (the same fit as no preset).
* ``"reference"``: the training of the authors' public CGPDM code, as described in issue #29:
  X initialised by (unscaled) PCA of the stacked training meshes; every kernel parameter
  (``w_y``, ``λ_y``, ``σ_y``, ``w_x``, ``λ_x``, ``φ``, ``σ_x``) initialised at 1; the advanced
  kernels (dynamics: SE + linear with bias + white noise, target Δ = x_{t+1} − x_t, one step
  back); a fixed numerical noise ``σ_num = 10⁻³`` added to both GPs (``σ² = σ_num² +
  exp(raw)``, see :attr:`Preset.noise_std_floors`); ``L_y + L_x`` (``λ = 1``);
  ``torch.optim.LBFGS(lr=0.01, max_iter=20, history_size=7, line_search_fn="strong_wolfe")``
  (torch's ``max_eval`` and tolerances) stepped 26 times, no convergence test, no validation.
  The rollout start is the mean of the training sequences' first latent states, as for every
  fit (:attr:`cgpdm.CGPDM.x0`).

Ablations are :func:`dataclasses.replace` of these (e.g. ``replace(PRESETS["default"],
init="reference")``), passed as ``preset=`` the same way.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["FIT_KEYS", "INITS", "PRESETS", "REFERENCE", "Preset", "resolve_preset"]

#: ``Preset.init``: ``"default"``: X = PCA scores scaled to a unit-variance first component,
#: data-scaled hyperparameters (:class:`cgpdm.parameters.GPDMParameters`); ``"reference"``: X =
#: the unscaled PCA scores, every kernel parameter and ``w_y``, ``w_x`` at 1.
INITS = ("default", "reference")

#: The :class:`cgpdm.fitting.FitOptions` a preset may set (the optimiser schedule; not data or hooks).
FIT_KEYS = ("max_iter", "tol", "history_size", "lr", "step_iterations", "max_eval", "tolerance_grad",
            "tolerance_change", "optimise_latents", "latent_warmup", "validation_every", "patience")


@dataclass(frozen=True)
class Preset:
    """A named fit configuration (validated on construction).

    Attributes:
        name: a label (stored with a fitted model).
        fit: :class:`cgpdm.fitting.FitOptions` values (keys of :data:`FIT_KEYS`).
        init: one of :data:`INITS`.
        noise_std_floors: ``(σ_y,num, σ_x,num)``: fixed noise standard deviations added to the
            latent-map and dynamics GPs, ``σ² = σ_num² + exp(raw)`` (the reference code's
            ``sigma_n_num``); ``None``: none (the model's relative ``dynamics_noise_floor`` may
            apply instead; the two cannot be combined).
        balance: ``λ`` of ``L_y + λ·L_x`` for this fit; ``None``: the model's ``balance``.
        structures: the structures the preset applies to.
    """

    name: str
    fit: dict[str, Any] = field(default_factory=dict)
    init: str = "default"
    noise_std_floors: tuple[float, float] | None = None
    balance: float | None = None
    structures: tuple[str, ...] = ("naive", "advanced")

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Preset.name must be a non-empty string, got {self.name!r}")
        unknown = sorted(set(self.fit) - set(FIT_KEYS))
        if unknown:
            raise ValueError(f"Preset.fit may set only {list(FIT_KEYS)}, got {unknown}")
        if self.init not in INITS:
            raise ValueError(f"Preset.init must be one of {INITS}, got {self.init!r}")
        if self.noise_std_floors is not None:
            floors = tuple(self.noise_std_floors)
            if len(floors) != 2 or not all(_nonnegative(v) for v in floors):
                raise ValueError(f"Preset.noise_std_floors must be None or two non-negative finite floats, "
                                 f"got {self.noise_std_floors!r}")
            object.__setattr__(self, "noise_std_floors", (float(floors[0]), float(floors[1])))
        if self.balance is not None and not (_nonnegative(self.balance) and self.balance > 0):
            raise ValueError(f"Preset.balance must be None or a positive finite float, got {self.balance!r}")
        if self.init == "reference" or self.noise_std_floors is not None:
            if tuple(self.structures) != ("advanced",):
                raise ValueError("init='reference' and noise_std_floors apply to the advanced structure only: "
                                 "structures must be ('advanced',)")

    @property
    def noise_floors(self) -> tuple[float, float]:
        """``(σ_y,num², σ_x,num²)``: the variance floors of the two white-noise kernels (0 without)."""
        if self.noise_std_floors is None:
            return 0.0, 0.0
        return self.noise_std_floors[0] ** 2, self.noise_std_floors[1] ** 2

    def model_config(self) -> dict[str, Any]:
        """The model settings (everything but :attr:`fit`), JSON-serialisable, for a model file."""
        config = asdict(self)
        del config["fit"]
        config["structures"] = list(self.structures)
        config["noise_std_floors"] = None if self.noise_std_floors is None else list(self.noise_std_floors)
        return config

    @classmethod
    def from_model_config(cls, config: dict[str, Any]) -> Preset:
        """Inverse of :meth:`model_config` (``fit`` empty: a loaded model is not refitted by it)."""
        floors = config.get("noise_std_floors")
        return cls(name=config["name"], init=config["init"],
                   noise_std_floors=None if floors is None else (floors[0], floors[1]),
                   balance=config.get("balance"), structures=tuple(config["structures"]))


def _nonnegative(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(float(value)) \
        and float(value) >= 0


#: The reference implementation's training (see the module docstring).
REFERENCE = Preset(
    name="reference",
    fit={"max_iter": 26, "step_iterations": 20, "lr": 0.01, "history_size": 7, "max_eval": 25,
         "tolerance_grad": 1e-7, "tolerance_change": 1e-9, "tol": None, "optimise_latents": True,
         "latent_warmup": 0},
    init="reference", noise_std_floors=(1e-3, 1e-3), balance=1.0, structures=("advanced",))

#: The named presets of ``fit(preset=NAME)``.
PRESETS: dict[str, Preset] = {"default": Preset(name="default"), "reference": REFERENCE}


def resolve_preset(preset: object) -> Preset:
    """The :class:`Preset` of a name of :data:`PRESETS` or a :class:`Preset` itself.

    Raises:
        ValueError: an unknown name (the message names the allowed ones).
        TypeError: neither a string nor a :class:`Preset`.
    """
    if isinstance(preset, Preset):
        return preset
    if isinstance(preset, str):
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; allowed: {sorted(PRESETS)}")
        return PRESETS[preset]
    raise TypeError(f"preset must be None, one of {sorted(PRESETS)} or a cgpdm.presets.Preset, got {preset!r}")
