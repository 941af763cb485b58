"""Every random stream of ``agents``, named: one small function per stream, returning exactly the
seeds and generators the code has always used (published numbers depend on them).

A run has one integer ``seed`` (``MBRLConfig.seed``, a script's ``--seed``). Everything random is
derived from it here, never by arithmetic at the call site. Env seeds are the integers passed to
``env.reset(seed=...)`` (gymnasium seeds the env's generator with ``SeedSequence(env_seed)``, as
``np.random.default_rng(env_seed)`` does; the goal of an episode is drawn from that stream).

Streams (function: value, what for):

* :func:`oscillation_params_rng`: ``default_rng(seed)``, the (γ, f_Y, f_Z) of the oscillation-law episodes;
* :func:`oscillation_episode_seed`: ``1000·seed + i``, env seed of oscillation episode ``i``;
* :func:`min_jerk_goal_rng`: ``default_rng(seed + 7919)``, goals of the initial min-jerk transports;
* :func:`min_jerk_episode_seed`: ``1000·seed + 500 + i``, env seed of initial min-jerk episode ``i``;
* :func:`min_jerk_noise_seed`: ``1000·seed + i``, action-noise seed of initial min-jerk episode ``i``;
* :func:`collection_episode_seeds`: ``20000 + 1000·seed + 50·it + i``, env seeds of the episodes the
  MBRL loop collects in iteration ``it``;
* :func:`collection_noise_seed`: ``100·seed + it``, their action-noise seed;
* :func:`policy_seed`: first word of ``SeedSequence([seed, it])``, the latent policy's seed in MBRL iteration ``it``;
* :func:`evaluation_env_seeds`: ``10000 + 97·seed + i``, env seeds (and so goals) of the evaluation
  episodes (the MBRL loop's and :func:`agents.loop.evaluation.eval_goals`);
* :func:`evaluation_goal_rng`: ``default_rng(env_seed)``, the goal of the evaluation episode of ``env_seed``;
* :func:`vec_env_goal_rng`: ``default_rng(seed + i)``, goal draws of env ``i`` of a ``VecCGPDMSurrogate``;
* :func:`split_rng`: ``SeedSequence(seed, spawn_key=(k,))``, the paper's test/pool split of range key ``k``;
* :func:`training_draw_rng`: ``SeedSequence(seed, spawn_key=(k, n, j))``, the paper's training draw
  ``j`` of size ``n``.

Offsets of the evaluation seed: scripts evaluate a run of seed ``s`` on the evaluation goals of
``s + HELD_OUT_SEED_OFFSET`` (:data:`HELD_OUT_SEED_OFFSET`, 1000), and pick among trained policies on
those of ``s + SELECTION_SEED_OFFSET`` (:data:`SELECTION_SEED_OFFSET`, 2000,
:mod:`agents.loop.policy_selection` and the recipe's checks on the cloth); the recipe confirms a thin
margin on those of ``s + CONFIRMATION_SEED_OFFSET`` (:data:`CONFIRMATION_SEED_OFFSET`, 3000).

Why they do not overlap (checked for seeds 0..9 by ``tests/test_seeding.py``): with fewer than
500 initial episodes, training env seeds of seed ``s`` lie in ``[1000·s, 1000·s + 1000)`` ⊂
``[0, 10000)`` (oscillation in the lower, min-jerk in the upper half), the loop's collected
episodes (< 50 per iteration, < 20 iterations) in ``[20000, 30000)``, evaluation env seeds in
``[10000, 10873 + n)``, held-out evaluation in ``[107000, ...)``, selection in ``[204000, ...)`` and confirmation in ``[301000, ...)``.
This holds for the published seeds, not for every seed: from seed 10 on, training env seeds reach
the evaluation range of seed 0 (and within seed 11 itself, 1000·11 + 67 = 10000 + 97·11).

Known coincidences, kept because published numbers depend on them: an action-noise seed is an
integer like an env seed, and the same integer gives the same PCG64 stream in both roles, so
``min_jerk_noise_seed(s, i) == oscillation_episode_seed(s, i)`` and ``collection_noise_seed``
meets env seeds of other runs; the streams are used for different draws (action noise vs the
env's reset), so no sample is reused for the same purpose.

Streams this module does not own: :func:`agents.control.latent_policy.train_latent_policy` derives
its goal, noise and initialisation generators from ``SeedSequence(config.seed).spawn(3)`` and its
validation goals from ``default_rng([config.seed, 1, i])``; torch generators
(:class:`~agents.control.surrogate.SurrogateBatch`, :class:`~agents.control.mpc.CEMPlanner`), the
:class:`~agents.control.baselines.RandomPolicy` and the models (``CGPDM(..., seed=seed)``) take the
user's seed as is.

New streams: use ``np.random.SeedSequence([seed, STREAM_ID, ...])`` with a new named function here
and a new ``STREAM_ID`` of at least :data:`FIRST_NEW_STREAM_ID`: :func:`policy_seed` already takes
``[seed, iteration]`` for every iteration and the latent policy ``[seed, 1, i]``, and
``SeedSequence`` pads its entropy with zeros (``[s, k]`` and ``[s, k, 0]`` are the same stream), so
small ids would collide with those.
"""

from __future__ import annotations

from typing import Any

import numpy as np

HELD_OUT_SEED_OFFSET = 1_000
"""Scripts evaluate a run of seed ``s`` on the goals of seed ``s + HELD_OUT_SEED_OFFSET``
(:func:`evaluation_env_seeds`): goals no training or model-based loop of seed ``s`` collected or evaluated on."""

SELECTION_SEED_OFFSET = 2 * HELD_OUT_SEED_OFFSET
"""The selection goals of a run of seed ``s`` are the evaluation goals of seed ``s + SELECTION_SEED_OFFSET``."""

CONFIRMATION_SEED_OFFSET = 3 * HELD_OUT_SEED_OFFSET
"""The goals on which :func:`agents.run_recipe` confirms a check with a thin margin: the evaluation goals
of seed ``s + CONFIRMATION_SEED_OFFSET`` (env seeds from 301000, above every selection goal of seeds < 1000)."""

FIRST_NEW_STREAM_ID = 1_000_001
"""The smallest ``STREAM_ID`` a new ``SeedSequence([seed, STREAM_ID, ...])`` stream may take (see the module docstring)."""


def oscillation_params_rng(seed: Any) -> np.random.Generator:
    """The generator of the oscillation-law parameters (γ, f_Y, f_Z) of ``seed``'s episodes, one draw per episode."""
    return np.random.default_rng(seed)


def oscillation_episode_seed(seed: Any, i: int) -> Any:
    """Env seed of the ``i``-th oscillation-law episode of ``seed``: ``1000·seed + i``."""
    return seed * 1000 + i


def min_jerk_goal_rng(seed: Any) -> np.random.Generator:
    """The generator of the goals of the initial min-jerk transports of ``seed``: ``default_rng(seed + 7919)``."""
    return np.random.default_rng(seed + 7919)


def min_jerk_episode_seed(seed: Any, i: int) -> Any:
    """Env seed of the ``i``-th initial min-jerk episode of ``seed``: ``1000·seed + 500 + i``."""
    return seed * 1000 + 500 + i


def min_jerk_noise_seed(seed: Any, i: int) -> Any:
    """Action-noise seed of the ``i``-th initial min-jerk episode of ``seed``: ``1000·seed + i``
    (the same integer as :func:`oscillation_episode_seed`, in another role; see the module docstring)."""
    return seed * 1000 + i


def collection_episode_seeds(seed: Any, iteration: int, n: int) -> list[Any]:
    """Env seeds of the ``n`` episodes the MBRL loop collects in ``iteration``: ``20000 + 1000·seed + 50·it + i``."""
    return [20_000 + 1000 * seed + 50 * iteration + i for i in range(n)]


def collection_noise_seed(seed: Any, iteration: int) -> Any:
    """Action-noise seed of the episodes the MBRL loop collects in ``iteration``: ``100·seed + it``."""
    return seed * 100 + iteration


def policy_seed(seed: Any, iteration: int) -> int:
    """The latent policy's seed in MBRL ``iteration``: the first word of ``SeedSequence([seed, iteration])``."""
    return int(np.random.SeedSequence([seed, iteration]).generate_state(1)[0])


def evaluation_env_seeds(seed: Any, n: int) -> list[Any]:
    """Env seeds of the ``n`` fixed evaluation episodes of ``seed``: ``10000 + 97·seed + i``
    (the MBRL loop's evaluation and :func:`agents.loop.evaluation.eval_goals`)."""
    return [10_000 + 97 * seed + i for i in range(n)]


def evaluation_goal_rng(env_seed: Any) -> np.random.Generator:
    """The generator whose first goal draw is the goal of the evaluation episode of ``env_seed``."""
    return np.random.default_rng(env_seed)


def vec_env_goal_rng(seed: Any, i: int) -> np.random.Generator:
    """The goal generator of env ``i`` of a :class:`~agents.control.vec_surrogate.VecCGPDMSurrogate`
    seeded ``seed``: ``default_rng(seed + i)`` (unseeded for ``seed=None``)."""
    return np.random.default_rng(None if seed is None else seed + i)


def split_rng(seed: Any, range_key: int) -> np.random.Generator:
    """The paper's test/pool split generator of range key ``range_key`` (``round(1000·R)``):
    ``SeedSequence(seed, spawn_key=(range_key,))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(range_key,)))


def training_draw_rng(seed: Any, range_key: int, size: int, draw: int) -> np.random.Generator:
    """The paper's generator of training draw ``draw`` of ``size`` trajectories of range key
    ``range_key``: ``SeedSequence(seed, spawn_key=(range_key, size, draw))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(range_key, size, draw)))
