"""The study modules moved out of the scripts (issue 28), tested in-process: the CGPDM and scale benchmarks'
cases, the bit-identity record and its comparison, the task qualification, the agent training's files, the
docs' generated blocks and the isolated-case protocol."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from agents.loop.rollouts import EpisodeBatch

# ---------------------------------------------------------------------------- the isolated-case protocol


def test_serve_case_prints_the_result_of_the_case_with_the_threads_set(capsys) -> None:
    import torch

    from agents.studies.isolated import PREFIX, peak_rss_mb, serve_case

    previous = torch.get_num_threads()
    seen = []
    try:
        serve_case(lambda case, settings: seen.append((case, settings, torch.get_num_threads())) or {"ok": case},
                   ["--case", "fit:3", "--settings", json.dumps({"a": [1, 2]}), "--threads", "1"])
    finally:
        torch.set_num_threads(previous)
    assert seen == [("fit:3", {"a": [1, 2]}, 1)]
    assert capsys.readouterr().out == PREFIX + '{"ok": "fit:3"}\n'
    assert peak_rss_mb() > 1.0


@pytest.mark.slow
def test_run_isolated_returns_the_childs_result_and_names_a_failed_case() -> None:
    from agents.studies.isolated import run_isolated
    from agents.studies.scale_benchmark import MODULE, FitSettings

    settings = asdict(FitSettings(inducing=5, max_iter=1, n_test=1))
    out = run_isolated(MODULE, "sparse:2", settings, threads=1)
    assert out["kind"] == "sparse" and out["P"] == 2 and out["rss_mb"] >= 0
    with pytest.raises(RuntimeError, match="benchmark case nosuch:2 failed"):
        run_isolated(MODULE, "nosuch:2", settings, threads=1)


# ---------------------------------------------------------------------------- CGPDM benchmark


def test_cgpdm_benchmark_config_orders_its_cases_and_refuses_bad_settings() -> None:
    from agents.studies.cgpdm_benchmark import CGPDMBenchmarkConfig

    config = CGPDMBenchmarkConfig(sizes=[5, 20], batch_sizes=[1])
    assert config.sizes == (5, 20)
    assert config.cases == ["fit:10", "fit:5", "fit:20", "rollout:1", "encode"]  # the rollout model's fit first
    assert CGPDMBenchmarkConfig(sizes=(10,)).cases[:2] == ["fit:10", "rollout:1"]
    for kwargs, name in (({"balance": "x"}, "balance"), ({"structure": "deep"}, "structure"), ({"sizes": ()}, "sizes"),
                         ({"repeats": 0}, "repeats"), ({"seed": 2**63 - 1}, "seed")):
        with pytest.raises(ValueError, match=name):
            CGPDMBenchmarkConfig(**kwargs)


def test_cgpdm_benchmark_cases_in_process_and_their_report(tmp_path, monkeypatch) -> None:
    from agents.studies import cgpdm_benchmark as bench

    monkeypatch.setattr(bench, "ROLLOUT_MODEL_P", 2)  # the rollout model fitted on 2 sequences: seconds, not 10
    config = bench.CGPDMBenchmarkConfig(sizes=(2,), max_iter=1, batch_sizes=(2,), horizon=4, n_test=1, repeats=1)
    source = bench.write_data(tmp_path, config)
    assert source.startswith("lifted pendulum")
    settings = {"workdir": str(tmp_path), "config": asdict(config)}
    fit = bench.run_case("fit:2", settings)
    assert (tmp_path / "model.pt").is_file()  # the rollout and encode cases load it
    assert (fit["P"], fit["N"], fit["iterations"]) == (2, 202, 1)
    assert math.isfinite(fit["test_error"]) and fit["eval_s"] > 0
    rollout = bench.run_case("rollout:2", settings)
    assert (rollout["B"], rollout["T"]) == (2, 4) and rollout["latent_s"] > 0
    encode = bench.run_case("encode", settings)
    assert encode["M"] == 101 and encode["pca_error"] >= 0
    text = bench.report_cgpdm_benchmark(bench.CGPDMBenchmarkResult(config, source, [{**fit, "P": 10}], [rollout],
                                                                   encode))
    rows = [line for line in text.splitlines() if line.startswith("| 10 | 202 |")]
    assert len(rows) == 1 and f"| {fit['test_error']:.4f} |" in rows[0] and "≤ 30 s" in rows[0]  # P = 10's target
    assert "`encode` on 101 held-out meshes" in text and "| 2 | " in text


# ---------------------------------------------------------------------------- scale benchmark


def test_scale_benchmark_cases_in_process_and_the_table_with_its_verdicts() -> None:
    from agents.studies.scale_benchmark import (
        FitSettings,
        ScaleBenchmarkConfig,
        ScaleBenchmarkResult,
        report_scale_benchmark,
        run_case,
    )

    fit = FitSettings(inducing=5, max_iter=2, n_test=1)
    sparse = run_case("sparse:2", asdict(fit))
    exact = run_case("exact:2", asdict(fit))
    assert (sparse["kind"], sparse["P"], sparse["N"], len(sparse["M"])) == ("sparse", 2, 202, 2)
    assert exact["kind"] == "exact" and "M" not in exact and math.isfinite(exact["error"])
    with pytest.raises(ValueError, match="case must be"):
        run_case("dense:2", asdict(fit))
    config = ScaleBenchmarkConfig(trajectories=(2,), fit=fit)
    text = report_scale_benchmark(ScaleBenchmarkResult(config, [(exact, sparse), (None, {**sparse, "P": 3})]))
    assert text.endswith("at P = 20.\n") and "inducing = 5" in text
    row = next(line for line in text.splitlines() if line.startswith("| 2 |"))
    assert f"| {sparse['error'] / exact['error']:.3f} |" in row
    assert next(line for line in text.splitlines() if line.startswith("| 3 |")).count("—") == 4  # no exact fit
    fake = {"P": 20, "N": 2020, "M": [5, 5], "cpu_s": 1.0, "iterations": 1, "rss_mb": 1.0, "error": 1.0}
    rows = [({**fake, "error": 1.0}, {**fake, "error": 1.05}), (None, {**fake, "P": 50, "cpu_s": 200.0})]
    verdicts = report_scale_benchmark(ScaleBenchmarkResult(config, rows)).splitlines()[-2:]
    assert verdicts == ["- P = 50: sparse fit 200.0 CPU s: NOT met.", "- P = 20: RMSE ratio 1.050: met."]
    with pytest.raises(ValueError, match="structure"):
        FitSettings(structure="deep")


# ---------------------------------------------------------------------------- bit identity


def test_bit_identity_record_round_trip_and_comparison(tmp_path) -> None:
    from agents.studies.bit_identity import (
        BitIdentityConfig,
        compare,
        read_record,
        report_comparison,
        run_bit_identity,
        write_record,
    )

    result = run_bit_identity(BitIdentityConfig(cases=("pca_linear.no_controls",)))
    assert list(result.arrays) == ["pca_linear.no_controls"] and result.n_arrays > 10
    path = write_record(result, tmp_path / "record")
    assert path == tmp_path / "record.npz"  # np.savez's rule: .npz appended
    stored = read_record(path)
    comparison = compare(stored, result)
    assert comparison.ok and "pca_linear.no_controls" in report_comparison(comparison)
    key = next(k for k in stored if k.endswith("/coef.A"))
    tampered = {**stored, key: np.nextafter(stored[key], np.inf)}  # one bit off
    bad = compare(tampered, result)
    assert not bad.ok and bad.rows[0][3] == ["coef.A"]
    assert "NO  coef.A" in report_comparison(bad)
    everything = compare({**stored, "gone/x": np.zeros(1)}, type(result)(BitIdentityConfig(), result.arrays))
    assert not everything.ok and everything.rows[-1] == ("gone", 0, False, ["case missing from this run"])
    newer = compare({}, result)
    assert newer.rows == [("pca_linear.no_controls", result.n_arrays, False, ["case missing from the record"])]
    with pytest.raises(ValueError, match="unknown cases"):
        BitIdentityConfig(cases=("nosuch",))


def test_bit_identity_compares_bits_and_records_a_study_without_its_timings() -> None:
    from agents.studies.bit_identity import identical, numbers, study_cases

    nan = np.array([1.0, np.nan])
    assert identical(nan, nan.copy()) and not identical(np.array(0.0), np.array(-0.0))
    assert not identical(np.zeros(2), np.zeros(2, dtype=np.float32)) and not identical(np.zeros(2), np.zeros((1, 2)))
    record = numbers({"rows": [{"success": 1.0, "wall_s": 3.2, "plan_ms": 1.0, "name": "a", "note": None}],
                      "curve": [0.5, 1], "vs_old_default": 2.0, "batch": EpisodeBatch(success=[True, False])})
    assert set(record) == {"rows.0.success", "rows.0.name", "rows.0.note", "curve", "batch.success"}  # no empty lists
    assert record["curve"].dtype == np.float64 and record["rows.0.note"] == np.asarray("None")
    assert record["batch.success"].dtype == bool
    assert {"study.policy_study", "study.models_benchmark", "study.balance", "study.mpc_benchmark"} <= set(study_cases())


@pytest.mark.slow
def test_every_study_case_gives_the_same_record_twice() -> None:
    from agents.studies.bit_identity import BitIdentityConfig, compare, run_bit_identity, study_cases

    config = BitIdentityConfig(cases=tuple(study_cases()))
    first = run_bit_identity(config)
    comparison = compare({f"{c}/{k}": v for c, arrays in first.arrays.items() for k, v in arrays.items()},
                         run_bit_identity(config))
    assert comparison.ok, comparison.rows


# ---------------------------------------------------------------------------- task qualification


def test_threshold_sweep_marks_the_thresholds_that_would_qualify() -> None:
    from agents.studies.task_qualification import SWEEP_SPEEDS, TRUE_SIM_PLANNER, threshold_sweep

    # scripted: settled but far; planner: near and slow on 9 of 10 goals -> qualifies at (0.04 m, 0.08 m/s)
    scripted = EpisodeBatch(final_distance=[0.05] * 10, final_speed=[0.01] * 10)
    planner = EpisodeBatch(final_distance=[0.02] * 10, final_speed=[0.05] * 9 + [0.2])
    sweep = threshold_sweep({"mj": scripted, TRUE_SIM_PLANNER: planner}, ["mj"])
    row_004 = next(line for line in sweep.splitlines() if line.startswith("| 0.04 |"))
    cells = row_004.split(" | ")[1:]
    assert cells[SWEEP_SPEEDS.index(0.08)].startswith("0.00 \\| 0.90 ✓")
    assert "✓" not in cells[SWEEP_SPEEDS.index(0.04)]  # 0.05 m/s is not below 0.04
    row_006 = next(line for line in sweep.splitlines() if line.startswith("| 0.06 |"))
    assert "✓" not in row_006  # the scripted controller succeeds there
    alone = threshold_sweep({"mj": scripted}, ["mj"])
    assert all(cell.endswith("\\| –") for line in alone.splitlines()[4:] for cell in line.strip(" |").split(" | ")[1:])


def test_task_qualification_without_the_planner_writes_its_four_files(tmp_path) -> None:
    from agents.studies.task_qualification import (
        TaskQualificationConfig,
        report_task_qualification,
        run_task_qualification,
        write_task_qualification,
    )

    lines: list[str] = []
    config = TaskQualificationConfig(goals=1, fractions=(0.5,), skip_planner=True)
    result = run_task_qualification(config, echo=lines.append)
    assert [row["controller"] for row in result.rows] == ["min-jerk, move = 0.5 × deadline", "random"]
    assert result.scripted == ["min-jerk, move = 0.5 × deadline"] and len(lines) == 2
    text = report_task_qualification(result)
    assert text.startswith("Deadline transport on the true sim") and "| distance < (m) |" in text
    written = write_task_qualification(result, tmp_path / "out")
    assert [p.name for p in written] == ["qualify_task.md", "qualify_task.csv", "qualify_task_goals.csv",
                                         "qualify_task_sweep.md"]
    assert written[2].read_text().splitlines()[1].startswith('"min-jerk, move = 0.5 × deadline",')
    for kwargs, name in (({"fractions": (0.0,)}, "fractions"), ({"fractions": ()}, "fractions"),
                         ({"goals": 0}, "goals"), ({"n_iters": 0}, "n_iters")):
        with pytest.raises(ValueError, match=name):
            TaskQualificationConfig(**kwargs)


# ---------------------------------------------------------------------------- agent training


def test_train_agent_config_and_its_files(tmp_path) -> None:
    from agents.control.latent_policy import TrainingHistory
    from agents.loop.mbrl import POLICY_LATENT_DIM
    from agents.studies.train_agent import TrainAgentConfig, sb3_logging, write_history

    assert TrainAgentConfig().fitted_latent_dim == POLICY_LATENT_DIM
    assert TrainAgentConfig(algo="ppo").fitted_latent_dim == 3 and TrainAgentConfig(latent_dim=4).fitted_latent_dim == 4
    for kwargs, name in (({"algo": "dqn"}, "algo"), ({"inner": "gp"}, "inner"), ({"noise": "loud"}, "noise"),
                         ({"goals": 0}, "goals"), ({"success_bonus": math.nan}, "success_bonus")):
        with pytest.raises(ValueError, match=name):
            TrainAgentConfig(**kwargs)
    assert sb3_logging(None, None) == {}
    assert sb3_logging(tmp_path / "tb", tmp_path / "csv") == {"tensorboard_log": str(tmp_path / "tb"),
                                                              "csv_log": tmp_path / "csv"}
    history = TrainingHistory(loss=[0.5, 0.25], eval_iteration=[0, 2], eval_success=[0.0, 1.0], eval_cost=[3.0, 1.0])
    path = write_history(history, tmp_path / "h.csv")
    assert path.read_text().splitlines() == [
        "iteration,training_loss,validation_success_in_model,validation_cost_in_model",
        "0,,0.0,3.0", "1,0.5,,", "2,0.25,1.0,1.0"]


# ---------------------------------------------------------------------------- the docs' generated blocks


def test_refresh_pages_rewrites_only_stale_pages_and_returns_their_blocks(tmp_path: Path) -> None:
    from agents.studies.docs_blocks import refresh_pages, stale_blocks

    (tmp_path / "docs").mkdir()
    page = "<!-- generated: docs/t.md -->\nold\n<!-- end generated -->\n"
    (tmp_path / "README.md").write_text(page, encoding="utf-8")
    (tmp_path / "docs" / "t.md").write_text("new\n", encoding="utf-8")
    (tmp_path / "docs" / "fresh.md").write_text("no blocks\n", encoding="utf-8")
    assert [b.label for b in stale_blocks(tmp_path)] == ["README.md:1 <- docs/t.md"]
    assert (tmp_path / "README.md").read_text(encoding="utf-8") == page  # listing rewrites nothing
    assert [b.source for b in refresh_pages(tmp_path)] == ["docs/t.md"]
    assert (tmp_path / "README.md").read_text(encoding="utf-8") == (
        "<!-- generated: docs/t.md -->\nnew\n\n<!-- end generated -->\n")
    assert refresh_pages(tmp_path) == [] and stale_blocks(tmp_path) == []
