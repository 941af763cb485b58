"""The studies moved out of the scripts (issue 28): the one open-loop error, the calibration metric, and tiny
runs of :mod:`agents.studies.balance` and :mod:`agents.studies.models_benchmark` checked against direct
computations."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from cgpdm import CGPDM, PCALinear, mean_node_distance
from cgpdm.metrics import node_coverage, open_loop_error


def _sequences(rng: np.random.Generator, B: int = 3, N: int = 6, nodes: int = 4) -> tuple[np.ndarray, np.ndarray]:
    return rng.normal(size=(B, N, 3 * nodes)), rng.normal(size=(B, N, 2))


# ---------------------------------------------------------------------------- the metrics


def test_open_loop_error_is_the_mean_of_the_metric_over_sequences() -> None:
    Ys, Us = _sequences(np.random.default_rng(0))
    seen = []

    def predict(U: np.ndarray) -> np.ndarray:
        seen.append(len(U))
        return np.vstack([np.zeros(12), np.cumsum(U[:, :1] * np.ones(12), axis=0)])  # [len(U) + 1, 12]

    expected = np.mean([mean_node_distance(Y, predict(U[: len(Y) - 1])) for Y, U in zip(Ys, Us)])
    seen.clear()
    assert open_loop_error(predict, list(Ys), list(Us), mean_node_distance) == expected
    assert seen == [5, 5, 5]  # controls trimmed to len(Y) - 1


def test_open_loop_error_with_start_and_batched() -> None:
    Ys, Us = _sequences(np.random.default_rng(1))

    def predict(U: np.ndarray, Y0: np.ndarray) -> np.ndarray:  # holds the start: one row more than U
        return np.repeat(Y0[..., None, :], U.shape[-2] + 1, axis=-2)

    per_sequence = open_loop_error(predict, list(Ys), list(Us), mean_node_distance, with_start=True)
    assert per_sequence == np.mean([mean_node_distance(Y, np.repeat(Y[:1], len(Y), 0)) for Y in Ys])
    batched = open_loop_error(predict, Ys, Us, mean_node_distance, with_start=True, batched=True)
    assert batched == mean_node_distance(Ys, np.repeat(Ys[:, :1], Ys.shape[1], 1))
    assert batched == pytest.approx(per_sequence, rel=1e-12)  # equal sequence lengths: the same mean
    assert math.isnan(open_loop_error(lambda U: U, [], []))


def test_node_coverage_counts_the_selected_nodes_coordinates_inside_k_sigma() -> None:
    Y = np.zeros((2, 6))  # two nodes
    mean = np.array([[0.5, 3.0, 0.0, 9.0, 9.0, 9.0], [1.9, -2.1, 0.0, 9.0, 9.0, 9.0]])
    var = np.ones_like(Y)
    assert node_coverage(Y, mean, var, [0]) == 4 / 6  # node 0: 0.5, 0, 1.9, 0 inside 2σ; 3.0, -2.1 outside
    assert node_coverage(Y, mean, var, [1]) == 0.0
    assert node_coverage(Y, mean, var, [0], k=4.0) == 1.0
    assert node_coverage(Y, mean, -var, [0]) == 2 / 6  # negative variance reads as 0: only the exact zeros


# ---------------------------------------------------------------------------- balance


BALANCE = dict(seeds=1, n_train=2, n_val=1, n_test=2, pool=3, max_iter=3, eval_every=1, val_every=1,
               balances=("1",), structures=("advanced",), progress=False)


@pytest.fixture(scope="module")
def balance_result():
    from agents.studies.balance import BalanceConfig, run_balance

    return run_balance(BalanceConfig(**BALANCE))


def test_balance_report_against_a_direct_fit(balance_result) -> None:
    from agents.studies.balance import BalanceConfig, load_sequences, report_balance

    config = BalanceConfig(**BALANCE)
    (Ys, Us, _), (_, U_test, Y_test) = load_sequences(config)
    order = np.random.default_rng(0).permutation(len(Ys))
    train = ([Ys[i] for i in order[:2]], [Us[i] for i in order[:2]])
    val = ([Ys[order[2]]], [Us[order[2]]])
    T = len(Y_test[0]) - 1
    U, Y = np.stack([u[:T] for u in U_test]), np.stack(Y_test)
    model = CGPDM(3, "advanced", balance=1.0, dynamics_noise_floor="auto", seed=0)
    model.fit(*train, max_iter=3, validation=val, validation_every=1, progress=False, optimise_latents="auto")
    early = mean_node_distance(Y, model.rollout(U)[1])
    base = PCALinear(3).fit(*train)
    baseline = np.mean([mean_node_distance(y, base.predict(u[: len(y) - 1])) for y, u in zip(Y_test, U_test)])

    (run,) = balance_result.runs
    assert run.early_stopped_error == early
    assert balance_result.baseline == {0: baseline}
    assert run.iterations[-1] == len(model.loss_history) - 1 and run.validation == dict(model.validation_history)
    lines = report_balance(balance_result).splitlines()
    assert len(lines) == 4 + 1 + 1  # caption, blank, header, rule, one sweep point, the baseline
    cells = [c.strip() for c in lines[4].split("|")[1:-1]]
    assert cells[:4] == ["advanced", "1", "auto", "auto"]
    assert cells[4] == f"{run.test_errors[-1]:.4f} ± 0.0000" and cells[7] == f"{early:.4f} ± 0.0000"
    assert lines[5].startswith(f"| PCA + linear baseline | — | — | — | {baseline:.4f} ± 0.0000 |")


def test_balance_writes_the_csv_and_figure_and_caches_the_data(balance_result, tmp_path) -> None:
    from agents.studies.balance import BalanceConfig, load_sequences, write_balance

    csv_path, png_path = write_balance(balance_result, tmp_path, "b")
    rows = list(csv.DictReader(io.StringIO(csv_path.read_text())))
    (run,) = balance_result.runs
    assert [int(r["iteration"]) for r in rows] == run.iterations
    assert [r["test_error_m"] for r in rows] == [f"{e:.6g}" for e in run.test_errors]
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cached = BalanceConfig(**BALANCE, data_cache=tmp_path / "data.npz")
    first = load_sequences(cached)
    assert cached.data_cache.exists()
    again = load_sequences(cached)
    assert all(np.array_equal(a, b) for part, other in zip(first, again) for x, y in zip(part, other)
               for a, b in zip(x, y))
    with pytest.raises(ValueError, match="holds"):
        load_sequences(BalanceConfig(**{**BALANCE, "pool": 4}, data_cache=cached.data_cache))


def test_balance_config_refuses_bad_labels() -> None:
    from agents.studies.balance import BalanceConfig

    for bad in ({"floors": ("-1",)}, {"balances": ("x",)}, {"latents": ("both",)}, {"structures": ()},
                {"seeds": 0}):
        with pytest.raises(ValueError):
            BalanceConfig(**{**BALANCE, **bad})


# ---------------------------------------------------------------------------- models benchmark


MODELS = dict(ranges=(60.0,), train=3, val=1, test=2, n_steps=20, dims=(3,), structures=("advanced",),
              max_iter=3, samples=2, scaling=(4,), scaling_iters=1, progress=False)


@pytest.fixture(scope="module")
def models_result():
    from agents.studies.models_benchmark import ModelsBenchmarkConfig, run_models_benchmark

    done = []
    result = run_models_benchmark(ModelsBenchmarkConfig(**MODELS), on_range=lambda r: done.append(len(r.ranges)))
    assert done == [1]
    return result


def test_models_benchmark_scores_against_a_direct_computation(models_result) -> None:
    from agents.model.cloth_model import ClothModel
    from agents.model.selection import validation_error
    from agents.studies.models_benchmark import ModelsBenchmarkConfig, collect, report_models_benchmark

    Ys, Us = collect(60.0, 3 + 1 + 2 + 1, ModelsBenchmarkConfig(**MODELS))
    test_Y, test_U = Ys[4:6], Us[4:6]
    model = ClothModel(PCALinear(3), frame="held_edge").fit(Ys[:3], Us[:3])
    Y = np.stack(test_Y)
    U = np.stack([u[: Y.shape[1] - 1] for u in test_U])
    direct = mean_node_distance(Y, model.rollout(U, ee0=model.held_edge_of(Y[:, 0])).Y)
    (scores,) = [r.scores for r in models_result.ranges]
    assert scores["pca3_held_edge"].error == direct
    assert scores["pca3_held_edge"].error == pytest.approx(validation_error(model, test_Y, test_U), rel=1e-9)
    horizon = scores["pca3_held_edge"].horizon
    assert sorted(horizon) == [0.5, 1.0]  # 20 steps of 0.05 s: the 2.5 and 5 s horizons do not fit
    prediction = model.rollout(U, ee0=model.held_edge_of(Y[:, 0])).Y
    assert horizon[0.5] == pytest.approx(mean_node_distance(Y[:, :11], prediction[:, :11]), rel=1e-12)
    assert horizon[1.0] == pytest.approx(direct, rel=1e-12)  # the whole 1 s prediction
    for key in ("selected", "cgpdm3_held_edge", "cgpdm3_world"):
        assert 0.0 <= scores[key].calibration_decoder <= 1.0 and 0.0 <= scores[key].calibration_sampled <= 1.0
    assert scores["pca3_held_edge"].calibration_decoder is None
    table = report_models_benchmark(models_result)
    assert table.splitlines()[0] == "| quantity | 60° |"
    assert f"| PCA(3) + linear, held_edge | {direct:.4f} |" in table
    assert f"| paper Table 1 (advanced, Sim [10]) | {0.09:.2f} |" in table
    assert [row["P"] for row in models_result.scale_rows] == [3, 4]
    assert "| P = 4 (N = 84) |" in table


def test_models_benchmark_files(models_result, tmp_path) -> None:
    from agents.studies.models_benchmark import report_models_benchmark, write_models_benchmark

    table = write_models_benchmark(models_result, tmp_path, "python scripts/bench_models.py --quick")
    assert table == report_models_benchmark(models_result)
    text = (tmp_path / "bench_models.md").read_text()
    assert text.startswith("`OMP_NUM_THREADS=1 python scripts/bench_models.py --quick`\n\n" + table + "\n")
    assert "### select_model, R = 60° (validation: 1 trajectories)" in text
    rows = list(csv.DictReader(io.StringIO((tmp_path / "bench_models.csv").read_text())))
    scores = models_result.ranges[0].scores
    assert [r["model"] for r in rows] == list(scores)
    assert [float(r["test_error_m"]) for r in rows] == [s.error for s in scores.values()]
    selection = (tmp_path / "bench_models_selection.csv").read_text().splitlines()
    assert selection[0].startswith("R_deg,") and len(selection) == 2 and selection[1].startswith("60,")
    assert (tmp_path / "bench_models.png").read_bytes()[:4] == b"\x89PNG"


# ---------------------------------------------------------------------------- executors: one interface, local or Ray


def _untimed(value: object) -> object:
    """``value`` without the measured times (keys ending in ``_s``: CPU or wall seconds), at any depth."""
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if not str(k).endswith("_s")}
    return [_untimed(v) for v in value] if isinstance(value, list) else value


def test_map_seeds_keeps_the_seed_order_and_refuses_an_unknown_backend() -> None:
    from agents.studies.cache import map_seeds, seed_backend
    from agents.studies.loop import LoopStudyConfig

    def row(seed: int, context: str) -> dict[str, object]:
        return {"seed": seed, "context": context}

    assert map_seeds(row, [3, 1], "c") == [{"seed": 3, "context": "c"}, {"seed": 1, "context": "c"}]
    with pytest.raises(ValueError, match="backend"):
        map_seeds(row, [0], "c", backend="dask")
    with pytest.raises(ValueError, match="backend"), seed_backend("dask"):
        pass
    with pytest.raises(ValueError, match="backend"):
        LoopStudyConfig(backend="threads")


def test_a_tiny_every_seed_study_gives_the_same_report_through_the_ray_backend(tmp_path) -> None:
    """The backend says where the seeds run, not what they compute: the same rows and report on Ray as
    locally, and the backend is no part of the cached settings (each cache serves the other backend)."""
    ray = pytest.importorskip("ray")
    from agents.studies.cache import seed_backend
    from agents.studies.every_seed import EverySeedConfig, report_every_seed, run_every_seed
    from tests.test_studies import TINY_RECIPE

    local = EverySeedConfig(seeds=(0, 3), goals=2, recipe=TINY_RECIPE, out_dir=tmp_path / "local")
    on_ray = EverySeedConfig(seeds=(0, 3), goals=2, recipe=TINY_RECIPE, workers=2, out_dir=tmp_path / "ray")
    expected = run_every_seed(local)
    try:
        with seed_backend("ray"):
            result = run_every_seed(on_ray)
            assert report_every_seed(run_every_seed(local)) == report_every_seed(expected)  # the local cache, read
    finally:
        ray.shutdown()
    assert report_every_seed(result) == report_every_seed(expected)
    assert _untimed(result.rows) == _untimed(expected.rows)  # every value but the measured seconds
    assert report_every_seed(run_every_seed(on_ray)) == report_every_seed(expected)  # the Ray cache, read locally
