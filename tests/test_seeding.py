"""agents.common.seeding: the named streams reproduce the historical seeds and first draws (they pin
the published numbers), and evaluation seeds never meet training-episode seeds for seeds 0..9."""

from __future__ import annotations

import numpy as np

from agents.common import seeding

SEEDS = range(10)
#: The largest settings of the published runs the overlap check covers.
N_INITIAL, N_PER_ITER, N_ITERATIONS, N_EVAL = 50, 10, 10, 100


def test_integer_streams_are_the_historical_formulas() -> None:
    for seed in (0, 1, 7):
        for i in (0, 3):
            assert seeding.oscillation_episode_seed(seed, i) == seed * 1000 + i
            assert seeding.min_jerk_episode_seed(seed, i) == seed * 1000 + 500 + i
            assert seeding.min_jerk_noise_seed(seed, i) == seed * 1000 + i
        for it in (0, 2):
            assert seeding.collection_episode_seeds(seed, it, 3) == [20_000 + 1000 * seed + 50 * it + i for i in range(3)]
            assert seeding.collection_noise_seed(seed, it) == seed * 100 + it
        assert seeding.evaluation_env_seeds(seed, 4) == [10_000 + 97 * seed + i for i in range(4)]
    assert seeding.evaluation_env_seeds(3, 3) == [10_291, 10_292, 10_293]
    assert seeding.collection_episode_seeds(2, 1, 2) == [22_050, 22_051]
    assert seeding.HELD_OUT_SEED_OFFSET == 1_000 and seeding.SELECTION_SEED_OFFSET == 2_000
    assert seeding.CONFIRMATION_SEED_OFFSET == 3_000


def test_policy_seed_is_the_first_word_of_the_seed_sequence() -> None:
    for seed, it in ((0, 0), (3, 2)):
        assert seeding.policy_seed(seed, it) == int(np.random.SeedSequence([seed, it]).generate_state(1)[0])
    assert [seeding.policy_seed(0, it) for it in range(3)] == [2_968_811_710, 3_964_924_996, 3_141_116_543]


def test_generator_streams_reproduce_their_first_draws() -> None:
    first = {
        "oscillation_params_rng(2)": (seeding.oscillation_params_rng(2), np.random.default_rng(2)),
        "min_jerk_goal_rng(2)": (seeding.min_jerk_goal_rng(2), np.random.default_rng(2 + 7919)),
        "evaluation_goal_rng(10_291)": (seeding.evaluation_goal_rng(10_291), np.random.default_rng(10_291)),
        "vec_env_goal_rng(5, 3)": (seeding.vec_env_goal_rng(5, 3), np.random.default_rng(8)),
        "split_rng(0, 45000)": (seeding.split_rng(0, 45_000),
                                np.random.default_rng(np.random.SeedSequence(0, spawn_key=(45_000,)))),
        "training_draw_rng(0, 45000, 10, 2)": (
            seeding.training_draw_rng(0, 45_000, 10, 2),
            np.random.default_rng(np.random.SeedSequence(0, spawn_key=(45_000, 10, 2)))),
    }
    for name, (ours, historical) in first.items():
        assert ours.random(3).tolist() == historical.random(3).tolist(), name
    assert seeding.min_jerk_goal_rng(0).random(2).tolist() == [0.6217577535206225, 0.3207553454347807]
    assert seeding.split_rng(0, 45_000).permutation(5).tolist() == [0, 2, 3, 1, 4]
    assert seeding.vec_env_goal_rng(None, 0).random() >= 0.0  # unseeded: draws, no error


OFFSETS = (0, seeding.HELD_OUT_SEED_OFFSET, seeding.SELECTION_SEED_OFFSET, seeding.CONFIRMATION_SEED_OFFSET)


def _training_env_seeds(seed: int) -> set[int]:
    initial = {seeding.oscillation_episode_seed(seed, i) for i in range(N_INITIAL)}
    initial |= {seeding.min_jerk_episode_seed(seed, i) for i in range(N_INITIAL)}
    collected = {s for it in range(N_ITERATIONS) for s in seeding.collection_episode_seeds(seed, it, N_PER_ITER)}
    return initial | collected


def test_evaluation_seeds_never_overlap_training_episode_seeds() -> None:
    training = set().union(*(_training_env_seeds(seed) for seed in SEEDS))
    for seed in SEEDS:
        for offset in OFFSETS:
            evaluation = set(seeding.evaluation_env_seeds(seed + offset, N_EVAL))
            assert not evaluation & training, (seed, offset, sorted(evaluation & training)[:5])
    streams = [{s for seed in SEEDS for s in seeding.evaluation_env_seeds(seed + offset, N_EVAL)} for offset in OFFSETS]
    for i, first in enumerate(streams):
        for second in streams[i + 1:]:
            assert not first & second


def test_the_initial_episode_seeds_of_one_run_are_distinct() -> None:
    for seed in SEEDS:
        assert len(_training_env_seeds(seed)) == 2 * N_INITIAL + N_ITERATIONS * N_PER_ITER


def test_the_call_sites_use_the_streams() -> None:
    from agents.loop import evaluation, mbrl, policy_selection
    from cloth_gym.tasks import DeadlineTransportTask

    assert mbrl.eval_seeds(4, 3) == seeding.evaluation_env_seeds(4, 3)
    seeds, goals = evaluation.eval_goals(DeadlineTransportTask(), 4, 2)
    assert seeds == seeding.evaluation_env_seeds(4, 2)
    assert goals[1].tolist() == DeadlineTransportTask().sample_goal_offset(np.random.default_rng(10_000 + 97 * 4 + 1)).tolist()
    assert evaluation.HELD_OUT_SEED_OFFSET is seeding.HELD_OUT_SEED_OFFSET
    assert policy_selection.SELECTION_SEED_OFFSET == seeding.SELECTION_SEED_OFFSET
    assert mbrl.policy_config(mbrl.MBRLConfig(seed=3), 2).seed == seeding.policy_seed(3, 2)
