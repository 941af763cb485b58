"""agents.model.presets: one home of the best-cloth-model recipe, re-exported at its old names."""

from __future__ import annotations

import pytest

import agents
from agents.loop import mbrl
from agents.model import presets
from agents.paper.experiments import build_model


def test_the_old_names_are_the_preset_functions() -> None:
    assert agents.fit_cloth_model is mbrl.fit_cloth_model is presets.fit_cloth_model
    assert mbrl.make_inner_model is presets.make_inner_model
    assert mbrl.POLICY_LATENT_DIM == agents.POLICY_LATENT_DIM == 6


def test_the_recipe() -> None:
    inner = presets.make_inner_model("cgpdm", 4, seed=2)
    assert (inner.latent_dim, inner.structure, inner.dynamics_noise_floor_value) == (4, "advanced", 1.0)
    assert presets.fit_options("cgpdm", 7) == {"optimise_latents": False, "max_iter": 7, "progress": False}
    assert presets.fit_options("pca") == {}
    model = presets.cloth_model("pca", 2)
    assert model.frame == "held_edge" and type(model.model).__name__ == "PCALinear"
    for call in (presets.make_inner_model, presets.fit_options, presets.cloth_model):
        with pytest.raises(ValueError, match="kind"):
            call("gp")


def test_the_paper_best_column_is_the_preset() -> None:
    model, fit_kwargs = build_model("best", seed=3, max_iter=9)
    preset = presets.cloth_model("cgpdm", 3, seed=3)
    assert repr(model) == repr(preset) and model.frame == preset.frame
    assert model.model.dynamics_noise_floor_value == preset.model.dynamics_noise_floor_value
    assert fit_kwargs == presets.fit_options("cgpdm", 9)
    pca, pca_kwargs = build_model("pca_linear")
    assert type(pca).__name__ == "PCALinear" and pca.latent_dim == 3 and pca_kwargs == {}


def test_the_sparse_kind_is_the_recipe_on_inducing_inputs_and_fits_a_cloth_model() -> None:
    from cgpdm import SparseCGPDM
    from tests.agents_models import training_episodes

    inner = presets.make_inner_model("sparse", 3, seed=1)
    assert isinstance(inner, SparseCGPDM) and inner.structure == "advanced"
    assert inner.dynamics_noise_floor_value == 1.0
    assert presets.fit_options("sparse", 5) == presets.fit_options("cgpdm", 5)
    data = training_episodes()
    model = presets.fit_cloth_model(data.Ys, data.Us, kind="sparse", max_iter=3, seed=1)
    mean, var = model.dynamics(model.x0[None], [[0.01, 0.0]])
    assert mean.shape == (1, 3) and bool((var > 0).all())
