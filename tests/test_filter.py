"""The latent filter of LatentObservationWrapper: the Gauss-Newton default agrees with the model's
exact MAP encode, tracks the mesh as well as the BFGS filter, and the wrapper refuses mismatched envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents.control.baselines import MinJerkController
from agents.control.wrappers import (
    LatentObservationWrapper,
    NormalizeAction,
    decode_means,
    gauss_newton_encode,
    observation_weights,
)
from cloth_gym import ClothDeadlineTransportEnv
from cloth_gym.envs.cloth_env import ClothDynamicsEnv
from tests.agents_models import TASK, tiny_model, training_episodes

# Gauss-Newton (5 steps) and encode (100 BFGS iterations) from the same dynamics prior land
# within this distance of each other, in units of the encoded latents' std per dimension
# (1 %): the objectives differ only in the observation variance's scale (the decoder's variance
# at x0 vs the model's noise variance), which moves the balance against the prior a little.
LATENT_TOLERANCE = 0.01


@pytest.fixture(scope="module")
def model():
    return tiny_model()


@pytest.fixture(scope="module")
def episodes():
    return training_episodes()


def _objective(model, weights, mesh, ee, x, x_prior, prior_var):
    mean = decode_means(model, x[None], ee[None])[0]
    return 0.5 * np.sum(weights * (mesh - mean) ** 2) + 0.5 * np.sum((x - x_prior) ** 2 / prior_var)


def test_gauss_newton_agrees_with_the_exact_map_encode(model, episodes):
    weights = observation_weights(model)
    prior_var = np.full(model.latent_dim, 1e-2)
    for episode in (0, 2):  # an oscillation and a min-jerk episode
        Y, U = episodes.Ys[episode], episodes.Us[episode]
        ee_all = model.held_edge_of(Y)
        X_ref = model.encode(Y, ee=ee_all, max_iter=100).double().numpy()  # fresh searches, no prior
        scale = X_ref.std(0)
        for t in range(1, Y.shape[0], 2):
            x_prior = model.dynamics(torch.as_tensor(X_ref[t - 1][None]),
                                     torch.as_tensor(U[t - 1][None]))[0].double().numpy()[0]
            exact = model.encode(Y[t][None], ee=ee_all[t][None], x_prior=x_prior[None],
                                 prior_var=prior_var[None], max_iter=100).double().numpy()[0]
            fast, decoded = gauss_newton_encode(model, Y[t], ee_all[t], x_prior, prior_var, weights, steps=5)
            assert np.all(np.abs(fast - exact) <= LATENT_TOLERANCE * scale), (episode, t, fast, exact)
            np.testing.assert_allclose(decoded, decode_means(model, fast[None], ee_all[t][None])[0], atol=1e-12)


def test_gauss_newton_never_increases_the_objective(model, episodes):
    weights = observation_weights(model)
    Y, U = episodes.Ys[0], episodes.Us[0]  # an oscillation episode
    ee_all = model.held_edge_of(Y)
    x = np.asarray(model.x0)
    prior_var = np.full(model.latent_dim, 1e-3)
    for t in range(1, Y.shape[0]):
        x_prior = model.dynamics(torch.as_tensor(x[None]), torch.as_tensor(U[t - 1][None]))[0].double().numpy()[0]
        for steps in (1, 3):
            new, _ = gauss_newton_encode(model, Y[t], ee_all[t], x_prior, prior_var, weights, steps=steps)
            assert _objective(model, weights, Y[t], ee_all[t], new, x_prior, prior_var) <= \
                _objective(model, weights, Y[t], ee_all[t], x_prior, x_prior, prior_var) + 1e-9
        x = new


def test_observation_weights_ignore_the_pinned_held_nodes(model):
    weights = observation_weights(model).reshape(-1, 3)
    assert np.all(weights[list(model.held_nodes)] == 0)
    assert np.all(np.isfinite(weights)) and (weights > 0).sum() > 0


def _filter_errors(model, filter_name, seeds=(0, 1)):
    env = LatentObservationWrapper(ClothDeadlineTransportEnv(task=TASK), model, filter=filter_name)
    errors = []
    try:
        for seed in seeds:
            _, info = env.reset(seed=seed)
            errors.append(info["latent_reconstruction_error"])
            plan = MinJerkController(TASK.episode_steps, 0.3).plan(np.asarray(env.unwrapped.goal_offset))
            for u in plan:
                obs, *_, info = env.step(u.astype(np.float32))
                assert env.observation_space.contains(obs)
                errors.append(info["latent_reconstruction_error"])
    finally:
        env.close()
    return float(np.mean(errors))


def test_default_filter_tracks_the_mesh_as_well_as_bfgs(model):
    env = LatentObservationWrapper(ClothDeadlineTransportEnv(task=TASK), model)
    assert env.filter == "gauss_newton"
    env.close()
    fast, bfgs = _filter_errors(model, "gauss_newton"), _filter_errors(model, "bfgs")
    assert fast <= 1.1 * bfgs + 1e-4, (fast, bfgs)  # m


class _OtherMeshModel:
    """A fitted model that claims another mesh size (everything else delegated)."""

    def __init__(self, model):
        self._model = model

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.__dict__["_model"], name)

    @property
    def observation_dim(self):
        return self._model.observation_dim - 3


def test_wrapper_refuses_a_model_of_another_mesh_size_and_a_taskless_env(model):
    with pytest.raises(ValueError, match="D = 189"):
        LatentObservationWrapper(ClothDeadlineTransportEnv(task=TASK), _OtherMeshModel(model))
    with pytest.raises(TypeError, match="no task"):
        LatentObservationWrapper(ClothDynamicsEnv(), model)
    with pytest.raises(ValueError, match="filter"):
        LatentObservationWrapper(ClothDeadlineTransportEnv(task=TASK), model, filter="newton")
    with pytest.raises(ValueError, match="gn_steps"):
        LatentObservationWrapper(ClothDeadlineTransportEnv(task=TASK), model, gn_steps=0)


@pytest.mark.parametrize("action", [np.array([0.5 + 0.5j, 0.0]), ["0.5", "0.1"], "0.5", [True, False],
                                    [np.nan, 0.0], np.zeros(3)])
def test_normalize_action_refuses_non_real_actions(action):
    env = NormalizeAction(gym.make("cloth_gym/ClothDeadlineTransport-v1", task=TASK))
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="action"):
            env.step(action)
    finally:
        env.close()
