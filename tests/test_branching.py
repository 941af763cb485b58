"""Surrogate episodes branched from real latent states: the filter replay, the starts, the rollout."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.control.branching import BranchStarts, branch_starts
from agents.control.latent_policy import LatentPolicy, LatentPolicyConfig, LatentRollout, train_latent_policy
from agents.control.wrappers import LatentObservationWrapper, filter_latents
from agents.loop.rollouts import run_episodes
from cloth_gym import ClothDeadlineTransportEnv
from tests.agents_models import TASK, tiny_model


class RecordingPolicy(LatentPolicy):
    """A LatentPolicy that keeps every observation batch it was asked to act on."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seen: list[torch.Tensor] = []

    def actions(self, obs):
        self.seen.append(obs.detach().clone())
        return super().actions(obs)


def _policy(rollout: LatentRollout, cls=LatentPolicy) -> LatentPolicy:
    policy = cls(rollout.d + 3 + TASK.goal_dim, 2, (8,), seed=3)
    with torch.no_grad():  # actions well away from zero, so that a branch that ignored them would show
        policy.net[-1].bias.copy_(torch.tensor([1.0, -0.5], dtype=torch.float64))
    return policy


@pytest.fixture(scope="module")
def policy_episodes():
    """Two true episodes of a fixed latent policy through the live filter, with their observations."""
    model = tiny_model()
    policy = _policy(LatentRollout(model, TASK))
    env = LatentObservationWrapper(ClothDeadlineTransportEnv(task=TASK), model)
    observations: list[np.ndarray] = []

    def act(obs):
        observations.append(np.asarray(obs))
        return policy(obs)

    try:
        batch = run_episodes(env, act, [11, 12])
    finally:
        env.close()
    return batch, np.stack(observations).reshape(2, TASK.episode_steps, -1)


def test_filter_replay_gives_the_latents_the_live_filter_showed(policy_episodes):
    batch, observations = policy_episodes
    model = tiny_model()
    d = model.latent_dim
    for Y, U, obs in zip(batch.Ys, batch.Us, observations):
        X = filter_latents(model, Y, U)
        assert X.shape == (TASK.episode_steps + 1, d)
        # the live observations are float32 and their held edge is the env's (1e-7 m from the mesh's)
        np.testing.assert_allclose(X[:-1], obs[:, :d], rtol=1e-4, atol=1e-4)


def test_filter_replay_refuses_mismatched_episodes():
    model = tiny_model()
    with pytest.raises(ValueError, match="U \\[T, 2\\]"):
        filter_latents(model, np.zeros((5, model.observation_dim)), np.zeros((5, 2)))


def test_branch_starts_are_the_filtered_states_with_the_episodes_goals(policy_episodes):
    batch, _ = policy_episodes
    model = tiny_model()
    starts = branch_starts(model, batch.Ys, batch.Us, batch.goals, TASK, last_start=6)
    assert len(starts) == 2 * 7
    assert starts.steps_done.tolist() == list(range(7)) * 2
    np.testing.assert_array_equal(starts.offsets[7:].numpy(), np.repeat(batch.goals[1][None], 7, axis=0))
    X = filter_latents(model, batch.Ys[1], batch.Us[1])
    np.testing.assert_array_equal(starts.X[7 + 4].numpy(), X[4])
    np.testing.assert_allclose(starts.ee[7 + 4].numpy(), model.held_edge_of(batch.Ys[1][4]))
    with pytest.raises(ValueError, match="steps"):
        branch_starts(model, [batch.Ys[0][:5]], [batch.Us[0][:4]], [batch.goals[0]], TASK)


def test_branched_rollouts_start_at_the_given_real_latent_states():
    """Row i acts first at step steps_done[i], seeing exactly its start (latent, held edge, steps left)."""
    model = tiny_model()
    rollout = LatentRollout(model, TASK)
    policy = _policy(rollout, RecordingPolicy)
    gen = torch.Generator().manual_seed(0)
    starts = BranchStarts(torch.as_tensor(model.x0)[None] + 0.1 * torch.randn(3, rollout.d, generator=gen,
                                                                                dtype=torch.float64),
                          torch.as_tensor(model.ee0)[None].repeat(3, 1) + torch.tensor([[0.0, 0.05, 0.0]]),
                          torch.tensor([[0.2, 0.0], [-0.1, 0.05], [0.0, 0.1]], dtype=torch.float64),
                          torch.tensor([0, 4, 9]))
    with torch.no_grad():
        rollout.run(policy, starts.offsets, None, LatentPolicyConfig(), start=starts)
    d = rollout.d
    for i, t0 in enumerate(starts.steps_done.tolist()):
        for t in range(t0 + 1):  # held still until its first action
            torch.testing.assert_close(policy.seen[t][i, :d], starts.X[i], rtol=0, atol=0)
            torch.testing.assert_close(policy.seen[t][i, d:d + 3], starts.ee[i], rtol=0, atol=0)
        expected = TASK.goal_features(starts.offsets[i:i + 1], torch.tensor([TASK.episode_steps - t0],
                                                                            dtype=torch.float64))[0]
        torch.testing.assert_close(policy.seen[t0][i, d + 3:], expected, rtol=0, atol=0)
        assert not torch.equal(policy.seen[t0 + 1][i, :d], starts.X[i])  # then it moves


def test_a_branch_from_a_rollouts_own_state_finishes_that_rollout():
    """Started at the state an episode reached after t0 steps, a branch ends where the episode ended."""
    model = tiny_model()
    rollout = LatentRollout(model, TASK)
    policy = _policy(rollout, RecordingPolicy)
    offsets = torch.tensor([[0.2, 0.0], [-0.25, 0.1]], dtype=torch.float64)
    config = LatentPolicyConfig(terminal_steps=3)
    with torch.no_grad():
        full = rollout.run(policy, offsets, None, config)
        t0 = 5
        state = policy.seen[t0]
        d = rollout.d
        start = BranchStarts(state[:, :d], state[:, d:d + 3], offsets, torch.full((2,), t0))
        branched = rollout.run(policy, offsets, None, config, start=start)
        at_start = rollout.run(policy, offsets, None, config,
                               start=BranchStarts(rollout.x0.expand(2, -1), rollout.ee0.expand(2, -1), offsets,
                                                  torch.zeros(2, dtype=torch.int64)))
    for key in ("distance", "speed", "cost"):  # equal up to the batch's summation order
        torch.testing.assert_close(branched[key], full[key], rtol=1e-9, atol=1e-12)
        torch.testing.assert_close(at_start[key], full[key], rtol=0, atol=0)
    assert branched["success"].tolist() == full["success"].tolist()


def test_a_start_too_close_to_the_deadline_is_refused():
    model = tiny_model()
    rollout = LatentRollout(model, TASK)
    T, K = TASK.episode_steps, 3
    start = BranchStarts(rollout.x0[None], rollout.ee0[None], torch.zeros(1, 2, dtype=torch.float64),
                         torch.tensor([T - K + 1]))
    with pytest.raises(ValueError, match="at most T - terminal_steps"):
        rollout.run(_policy(rollout), start.offsets, None, LatentPolicyConfig(terminal_steps=K), start=start)


def test_training_with_branches_uses_the_starts_and_needs_both_settings(policy_episodes):
    batch, _ = policy_episodes
    model = tiny_model()
    starts = branch_starts(model, batch.Ys, batch.Us, batch.goals, TASK)
    config = LatentPolicyConfig(iterations=2, batch_size=8, eval_every=2, eval_goals=4, hidden=(8,), seed=2,
                                branch_fraction=0.5)
    first, h1 = train_latent_policy(model, TASK, config, starts=starts)
    second, h2 = train_latent_policy(model, TASK, config, starts=starts)
    assert h1.loss == h2.loss  # seeded
    plain, h0 = train_latent_policy(model, TASK, LatentPolicyConfig(**{**config.__dict__, "branch_fraction": 0.0}))
    assert h0.loss != h1.loss
    with pytest.raises(ValueError, match="go together"):
        train_latent_policy(model, TASK, config)
    with pytest.raises(ValueError, match="go together"):
        train_latent_policy(model, TASK, LatentPolicyConfig(iterations=1), starts=starts)
    late = BranchStarts(starts.X[:1], starts.ee[:1], starts.offsets[:1], torch.tensor([TASK.episode_steps]))
    with pytest.raises(ValueError, match="no start"):
        train_latent_policy(model, TASK, config, starts=late)
    with pytest.raises(ValueError, match="branch_fraction"):
        LatentPolicyConfig(branch_fraction=1.5)


def test_branch_starts_refuse_bad_shapes():
    with pytest.raises(ValueError, match="ee"):
        BranchStarts(torch.zeros(2, 3), torch.zeros(2, 2), torch.zeros(2, 2), torch.zeros(2, dtype=torch.int64))
    with pytest.raises(ValueError, match="steps_done"):
        BranchStarts(torch.zeros(2, 3), torch.zeros(2, 3), torch.zeros(2, 2), torch.tensor([0.5, 1.0]))
    with pytest.raises(ValueError, match="finite"):
        BranchStarts(torch.full((1, 3), float("nan")), torch.zeros(1, 3), torch.zeros(1, 2), torch.zeros(1, dtype=torch.int64))


def test_the_loop_branches_from_its_goal_directed_episodes(tmp_path):
    """``run_mbrl`` with ``branch_fraction``: the starts are every step of the episodes after the
    oscillation-law ones, with their goals; a killed and resumed run gives the same log."""
    from agents.loop.mbrl import MBRLConfig, goal_directed_starts, load_checkpoint, run_mbrl

    settings = dict(initial_episodes=1, episodes_per_iter=1, eval_goals=1, max_iter=5, model_kind="pca",
                    agent="policy", task={"deadline_steps": 12}, policy_refine_iterations=2,
                    policy={"iterations": 2, "batch_size": 8, "eval_every": 2, "eval_goals": 4, "hidden": [8],
                            "branch_fraction": 0.5})
    straight = run_mbrl(MBRLConfig(iterations=2, **settings), tmp_path / "a", progress=False)
    run_mbrl(MBRLConfig(iterations=1, **settings), tmp_path / "b", progress=False)
    resumed = run_mbrl(MBRLConfig(iterations=2, **settings), tmp_path / "b", resume=True, progress=False)
    assert [row["success_rate"] for row in straight] == [row["success_rate"] for row in resumed]
    assert [row["final_distance"] for row in straight] == [row["final_distance"] for row in resumed]
    _, _, data, model = load_checkpoint(tmp_path / "a")
    # fitted on: 1 oscillation + 1 min-jerk episode, then 1 collected per iteration (not the evaluations)
    assert len(data.Us) == 2 + 2
    T = TASK.episode_steps
    assert [row["real_steps"] for row in straight] == [3 * T, 4 * T]
    assert [row["all_true_steps"] for row in straight] == [4 * T, 6 * T]  # + one evaluation episode each
    starts = goal_directed_starts(model, data, 1, TASK)
    n_goal_directed = len(data.Us) - 1
    assert len(starts) == n_goal_directed * TASK.episode_steps
    np.testing.assert_array_equal(starts.offsets[::TASK.episode_steps].numpy(), np.stack(data.goals[1:]))


def test_balanced_initial_goals_alternate_sides_and_keep_the_draws():
    """``initial_episodes(balanced_sides=True)``: the min-jerk goals alternate +ΔY/−ΔY with the same
    |ΔY| and ΔZ as the default draws; the oscillation episodes are untouched."""
    from agents.loop.mbrl import initial_episodes

    env = ClothDeadlineTransportEnv(task=TASK)
    try:
        plain = initial_episodes(env, 3, seed=5)
        balanced = initial_episodes(env, 3, seed=5, balanced_sides=True)
    finally:
        env.close()
    drawn, sided = np.stack(plain.goals[3:]), np.stack(balanced.goals[3:])
    np.testing.assert_array_equal(np.sign(sided[:, 0]), [1.0, -1.0, 1.0])
    np.testing.assert_array_equal(np.abs(sided), np.abs(drawn))
    for Y, Z in zip(plain.Ys[:3], balanced.Ys[:3]):
        np.testing.assert_array_equal(Y, Z)
    with pytest.raises(TypeError, match="balanced_sides"):
        initial_episodes(env, 1, seed=0, balanced_sides=1)
