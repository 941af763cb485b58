"""Choosing among policies on true episodes: same goals for all, ties broken by the margin, honest step count."""

from __future__ import annotations

import numpy as np
import pytest

from agents.loop.evaluation import HELD_OUT_SEED_OFFSET, eval_goals
from agents.loop.policy_selection import SELECTION_SEED_OFFSET, choose_on_true_episodes, selection_margin
from tests.agents_models import TASK, tiny_model


def _still(obs):
    return np.zeros(2, dtype=np.float32)


def _wild(obs):
    return np.array([0.05, -0.05], dtype=np.float32)  # 5 cm per step, one way: far past every goal


def test_chooses_by_success_then_margin_and_counts_every_true_step():
    model = tiny_model()
    name, rows = choose_on_true_episodes({"wild": (_wild, model), "still": (_still, model),
                                          "still again": (_still, model)}, TASK, n_episodes=2, seed=3)
    assert [row["controller"] for row in rows] == ["wild", "still", "still again"]
    assert all(row["success"] == 0.0 for row in rows)  # neither moves the cloth to the goal
    # the same goals for every candidate: identical policies score identically, to the bit
    assert rows[1]["final_distance_m"] == rows[2]["final_distance_m"]
    assert rows[0]["selection_margin"] > rows[1]["selection_margin"]
    assert name == "still"  # lower margin than "wild"; the first of two equal ones
    assert all(row["real_steps"] == 2 * TASK.episode_steps for row in rows)
    assert rows[1]["selection_margin"] == pytest.approx(selection_margin(rows[1], TASK), rel=0, abs=0)


def test_selection_goals_are_not_the_held_out_evaluation_goals():
    seeds = set(eval_goals(TASK, 0 + SELECTION_SEED_OFFSET, 50)[0])
    held_out = set(eval_goals(TASK, 0 + HELD_OUT_SEED_OFFSET, 50)[0])
    assert not seeds & held_out


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="at least one candidate"):
        choose_on_true_episodes({}, TASK)
    with pytest.raises(ValueError, match="n_episodes"):
        choose_on_true_episodes({"still": (_still, tiny_model())}, TASK, n_episodes=0)
