"""agents.paper.experiments / experiment_report and scripts/reproduce_paper.py: metric, splits, cache, a tiny sweep."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from agents.paper.experiments import (
    FitCache,
    FitSpec,
    data_digest,
    draw_training_set,
    group_errors,
    loo_jobs,
    run_fits,
    sim_jobs,
    sim_split,
    trajectory_errors,
)
from tests.synthetic import lifted_cloth_sequences
from tests.test_scripts import load_script


def tiny_datasets(n: int = 6, n_steps: int = 12, seed: int = 0) -> dict[float, SimpleNamespace]:
    """A cloth-shaped synthetic range: Y [n, N, 192] m, U [n, N, 2] (the second control column zero)."""
    Ys, Us, _ = lifted_cloth_sequences(n, n_steps, seed)
    U = np.stack([np.concatenate([np.hstack([u, np.zeros_like(u)]), np.zeros((1, 2))]) for u in Us])
    return {30.0: SimpleNamespace(Y=np.stack(Ys), U=U)}


# --------------------------------------------------------------------------- metric


def test_trajectory_error_on_hand_made_meshes():
    Y = np.zeros((2, 6))  # 2 time steps, 2 nodes
    Y_pred = Y.copy()
    Y_pred[1, 3:6] = [3.0, 4.0, 0.0]  # node 1 at t = 1 is 5 m away
    assert trajectory_errors(Y, Y_pred) == pytest.approx(5.0 / 4)
    batch = trajectory_errors(np.stack([Y, Y]), np.stack([Y, Y_pred + np.array([0, 0, 1.0] * 2)]))
    # second trajectory: every node 1 m off along Z, node 1 at t = 1 at distance sqrt(9 + 16 + 1)
    assert batch == pytest.approx([0.0, (3 + np.sqrt(26)) / 4])
    with pytest.raises(ValueError, match="shapes differ"):
        trajectory_errors(Y, Y[:1])
    with pytest.raises(ValueError, match="3·n_nodes"):
        trajectory_errors(np.zeros((2, 4)), np.zeros((2, 4)))


# --------------------------------------------------------------------------- splits


@pytest.mark.parametrize("range_deg", [30.0, 120.0])
@pytest.mark.parametrize("seed", [0, 7])
def test_split_never_leaks_test_trajectories(range_deg, seed):
    test, pool = sim_split(50, range_deg, seed, n_test=10)
    assert len(test) == 10 and len(pool) == 40
    assert not set(test) & set(pool) and set(test) | set(pool) == set(range(50))
    for size in (5, 10, 15, 20):
        for draw in range(5):
            train = draw_training_set(pool, size, draw, range_deg, seed)
            assert len(set(train)) == size and set(train) <= set(pool)
    assert sim_split(50, range_deg, seed) == (test, pool)  # seeded
    draws = {draw_training_set(pool, 10, d, range_deg, seed) for d in range(5)}
    assert len(draws) == 5


def test_sim_jobs_keep_the_test_set_out_of_every_training_set():
    datasets = {r: SimpleNamespace(Y=np.random.default_rng(0).normal(size=(20, 3, 6)), U=np.zeros((20, 3, 2)))
                for r in (30.0, 60.0)}
    jobs = sim_jobs(datasets, ("advanced", "naive"), sizes=(3, 5), n_draws=2, n_test=4, max_iter=1)
    assert len(jobs) == 2 * 2 * 2 * 2
    for job in jobs:
        Y = datasets[job.spec.range_deg].Y
        assert not set(job.spec.train) & set(job.spec.test)
        assert all(np.array_equal(a, Y[i]) for a, i in zip(job.Ys_test, job.spec.test))
        assert all(np.array_equal(a, Y[i]) for a, i in zip(job.Ys_train, job.spec.train))
    tests = {(j.spec.range_deg, j.spec.test) for j in jobs}
    assert len(tests) == 2  # one fixed test set per range
    pairs = {}
    for job in jobs:  # both structures see the same draw
        pairs.setdefault((job.spec.range_deg, job.spec.n_train, job.spec.draw), set()).add(job.spec.train)
    assert all(len(trains) == 1 for trains in pairs.values())
    with pytest.raises(ValueError, match="overlap"):
        FitSpec("sim", 30.0, "naive", 2, 0, (1, 2), (2, 3), 1, 0, "x")


def test_loo_jobs_hold_out_each_sequence_once():
    datasets = {90.0: SimpleNamespace(Y=np.zeros((10, 4, 6)), U=np.zeros((10, 4, 2)))}
    jobs = loo_jobs(datasets, ("advanced",), max_iter=1)
    assert sorted(j.spec.test for j in jobs) == [(k,) for k in range(10)]
    assert all(len(j.spec.train) == 9 and j.spec.test[0] not in j.spec.train for j in jobs)


def test_cached_fit_under_other_model_settings_is_refitted(tmp_path, monkeypatch):
    jobs = sim_jobs(tiny_datasets(), ("naive",), sizes=(3,), n_draws=1, n_test=2, max_iter=2)
    run_fits(jobs, tmp_path, workers=1, progress=False)
    assert FitCache(tmp_path).load(jobs[0].spec) is not None
    import agents.paper.experiments as experiments

    monkeypatch.setattr(experiments, "model_fingerprint", lambda spec: "other library defaults")
    assert FitCache(tmp_path).load(jobs[0].spec) is None


def test_cache_key_changes_with_data_and_corrupt_files_are_ignored(tmp_path):
    spec = FitSpec("sim", 30.0, "naive", 2, 0, (0, 1), (2,), 1, 0, data_digest(np.zeros((3, 2, 6)), np.zeros((3, 2, 2))))
    other = FitSpec("sim", 30.0, "naive", 2, 0, (0, 1), (2,), 1, 0, data_digest(np.ones((3, 2, 6)), np.zeros((3, 2, 2))))
    assert spec.key() != other.key()
    cache = FitCache(tmp_path)
    cache.path(spec).write_bytes(b"not an npz")
    assert cache.load(spec) is None


# --------------------------------------------------------------------------- sweep


def test_run_fits_caches_and_reruns_skip(tmp_path):
    jobs = sim_jobs(tiny_datasets(), ("advanced", "naive"), sizes=(3,), n_draws=1, n_test=2, max_iter=3)
    assert len(jobs) == 2
    first = run_fits(jobs, tmp_path, workers=1, progress=False)
    assert (first.n_fitted, first.n_cached) == (2, 0)
    assert len(list(tmp_path.glob("*.npz"))) == 2
    again = run_fits(jobs, tmp_path, workers=1, progress=False)
    assert (again.n_fitted, again.n_cached) == (0, 2)
    for a, b in zip(first.results, again.results):
        np.testing.assert_array_equal(a.errors, b.errors)
        assert b.cached and a.errors.shape == (2,) and np.all(a.errors > 0)
    grouped = group_errors(again)
    assert grouped["sim", 3, 30.0, "advanced"].shape == (1, 2)


def test_script_tiny_sweep_end_to_end(tmp_path):
    from cloth_gym.data import ClothDataset, export_csv

    data = tiny_datasets(n=5, n_steps=10)[30.0]
    nan = np.full(5, np.nan)
    export_csv(ClothDataset(data.Y, data.U, nan, nan, nan, np.zeros(5, bool), 30.0), tmp_path / "authors")
    script = load_script("reproduce_paper")
    out = tmp_path / "out"
    argv = ["--data-dir", str(tmp_path / "authors"), "--out", str(out), "--ranges", "30", "--sizes", "3",
            "--draws", "1", "--n-test", "2", "--max-iter", "3", "--models", "advanced", "naive", "--no-mocap",
            "--workers", "1", "--no-progress"]
    assert script.main(argv) == 0
    for name in ("table.md", "table.csv", "boxplot_sim.png", "frames.png", "latents.png", "loss_curves.png",
                 "prediction.gif", "timing.md"):
        assert (out / name).stat().st_size > 0, name
    table = (out / "table.md").read_text()
    assert "| Sim [3] |" in table and "Real [9]" in table and "p =" in table
    assert len(list((out / "cache").glob("*.npz"))) == 2
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "cache").glob("*.npz")}
    assert script.main(argv) == 0
    assert "2 from the cache" in (out / "timing.md").read_text()
    assert {p: p.stat().st_mtime_ns for p in (out / "cache").glob("*.npz")} == mtimes


@pytest.mark.slow  # starting Ray and its workers takes 20 s to minutes on a busy 2-core machine
def test_ray_backend_gives_the_local_numbers(tmp_path):
    ray = pytest.importorskip("ray")
    jobs = sim_jobs(tiny_datasets(), ("advanced", "naive"), sizes=(3,), n_draws=1, n_test=2, max_iter=3)
    local = run_fits(jobs, None, workers=1, threads=1, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_fits(jobs, tmp_path, backend="ray", workers=2, threads=1, progress=False)
    finally:
        ray.shutdown()
    assert remote.n_fitted == 2
    for a, b in zip(local.results, remote.results):
        np.testing.assert_array_equal(a.errors, b.errors)


def test_script_grids_resolve_their_data_sizes_and_overrides_win():
    script = load_script("reproduce_paper")
    quick, full = script.parse_args(["--quick"]), script.parse_args([])
    assert (quick.sizes, quick.draws, quick.n_trajectories, quick.mocap_sequences) == ((5, 10), 2, 25, 5)
    assert (full.sizes, full.draws, full.n_trajectories, full.mocap_sequences) == ((5, 10, 15, 20), 5, 50, 10)
    mine = script.parse_args(["--quick", "--n-trajectories", "40", "--mocap-sequences", "7"])
    assert (mine.n_trajectories, mine.mocap_sequences) == (40, 7)


def test_full_grid_cpu_uses_measured_cells_and_extrapolates_the_rest():
    from agents.paper.experiments import FitResult
    from agents.paper.reproduction import full_grid_cpu, measured_markdown

    empty = np.zeros(0)

    def fit(model, n_train, cpu_s, max_iter=200):
        spec = FitSpec("sim", 30.0, model, n_train, 0, tuple(range(n_train)), (n_train,), max_iter, 0, "d")
        return spec, FitResult(np.ones(1), 2 * cpu_s, empty, empty, empty, empty, cpu_s=cpu_s)

    pairs = [fit("naive", 5, 10.0), fit("naive", 5, 30.0), fit("naive", 10, 100.0, max_iter=100)]
    cpu, measured = full_grid_cpu(pairs)
    n_cell = 5 * 4  # draws × ranges of the full grid
    c = np.median([10.0 / (5 ** 2.3 * 200), 30.0 / (5 ** 2.3 * 200), 100.0 / (10 ** 2.3 * 100)])
    expected = 20.0 * n_cell + sum(c * n ** 2.3 * 200 * n_cell for n in (10, 15, 20))  # size 10 ran 100 its
    assert measured == {"naive": 1}
    assert cpu["naive"] == pytest.approx(expected)
    table = "\n".join(measured_markdown(pairs))
    assert "| sim | naive | 5 | 2 | 40.0 | 20.0 | 40 |" in table and "140 CPU-s" in table


def test_cached_only_reports_complete_cells_and_runs_nothing(tmp_path):
    jobs = sim_jobs(tiny_datasets(), ("advanced", "naive"), sizes=(3,), n_draws=2, n_test=2, max_iter=3)
    naive = [job for job in jobs if job.spec.model == "naive"]
    run_fits(naive + [next(job for job in jobs if job.spec.model == "advanced")], tmp_path, workers=1, progress=False)
    report = run_fits(jobs, tmp_path, workers=1, progress=False, cached_only=True)
    assert (report.n_fitted, report.n_missing, len(list(tmp_path.glob("*.npz")))) == (0, 1, 3)
    assert {spec.model for spec in report.specs} == {"naive"}  # advanced has 1 of its 2 draws: left out
    assert group_errors(report)["sim", 3, 30.0, "naive"].shape == (2, 2)


def test_script_report_only_without_cached_cells_fails_clearly(tmp_path, capsys):
    from cloth_gym.data import ClothDataset, export_csv

    data = tiny_datasets(n=5, n_steps=10)[30.0]
    nan = np.full(5, np.nan)
    export_csv(ClothDataset(data.Y, data.U, nan, nan, nan, np.zeros(5, bool), 30.0), tmp_path / "authors")
    script = load_script("reproduce_paper")
    argv = ["--data-dir", str(tmp_path / "authors"), "--out", str(tmp_path / "out"), "--ranges", "30", "--sizes", "3",
            "--draws", "1", "--n-test", "2", "--max-iter", "3", "--models", "naive", "--no-mocap", "--no-progress",
            "--report-only"]
    assert script.main(argv) == 2
    assert "nothing to report" in capsys.readouterr().err
    assert not list((tmp_path / "out").glob("cache/*.npz"))
