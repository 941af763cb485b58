"""Every entry point under scripts/ imports and parses its arguments (``--help`` exits 0).

Scripts are not imported by the library, so an API move that breaks one would otherwise
go unnoticed until a user runs it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from agents.studies import policy_study as ps

SCRIPTS = sorted((Path(__file__).resolve().parents[1] / "scripts").glob("*.py"))


def test_scripts_are_found():
    assert {"quickstart.py", "collect_data.py", "bench_env.py", "bench_cgpdm.py"} <= {s.name for s in SCRIPTS}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda path: path.name)
def test_script_help_runs(script: Path):
    result = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "usage" in result.stdout.lower()


def load_script(name: str):
    """Import ``scripts/<name>.py`` as the module ``script_<name>`` (scripts are not a package); it is
    registered in ``sys.modules`` because dataclasses look their module up."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"script_{name}",
                                                  Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_qualify_task_overrides():
    qualify = load_script("qualify_task")
    task = qualify.parse_task(["goal_range=0.3,0.15", "min_offset_y=0.1", "deadline_steps=12"])
    assert task.goal_range == (0.3, 0.15) and task.min_offset_y == 0.1 and task.deadline_steps == 12
    with pytest.raises(ValueError, match="DeadlineTransportTask field"):
        qualify.parse_task(["speed=0.1"])  # the threshold sweep: tests/test_study_modules.py


def test_calibrate_overrides_are_typed_like_the_config_defaults():
    calibrate = load_script("calibrate_cloth")
    from cloth_gym.sim import ClothConfig
    from cloth_gym.utils import field_overrides

    kwargs = field_overrides(ClothConfig, ["air_drag=0", "use_self_collision=yes", "solver_iterations=20",
                                           "initial_ee_position=0,0.1,1.5"], "--set")
    assert kwargs == {"air_drag": 0.0, "use_self_collision": True, "solver_iterations": 20,
                      "initial_ee_position": (0.0, 0.1, 1.5)}
    assert calibrate.field_overrides is field_overrides
    with pytest.raises(ValueError, match="--set expects name=value with a ClothConfig field"):
        field_overrides(ClothConfig, ["stiffness=3"], "--set")


def test_policy_study_tiny_run_counts_real_steps_and_reads_its_cache(tmp_path, capsys):
    """The study end to end at the smallest size: every row judged, the real steps it used counted,
    and a second run reads the cached stage instead of recomputing it."""
    study = load_script("policy_study")
    argv = ["--seeds", "0", "--goals", "1", "--episodes", "1", "--ppo-steps", "0", "--policy-iterations", "1",
            "--no-ablations", "--sb3", "--sac-steps", "512", "--sac-true", "--sac-true-steps", "64",
            "--sac-true-eval-every", "32", "--out-dir", str(tmp_path)]
    study.main(argv)
    cached = (tmp_path / "main_seed0.json").read_text()
    rows = {row["controller"]: row for row in __import__("json").loads(cached)["rows"]}
    assert set(rows) == {ps.RECIPE, ps.dim_name(3), ps.branch_name(ps.PolicyStudyConfig(episodes=1)),
                         "CEM MPC in the CGPDM (planning every step)", "scripted min-jerk", "random"}
    assert rows[ps.RECIPE]["real_steps"] == 2 * 20 and rows["scripted min-jerk"]["real_steps"] == 0
    sb3 = __import__("json").loads((tmp_path / "sb3_seed0.json").read_text())["rows"]
    assert [row["controller"] for row in sb3] == ["SAC in the CGPDM surrogate (512 steps)",
                                                  "SAC in the PCALinear surrogate (512 steps)"]
    sac_true = __import__("json").loads((tmp_path / "sac_true_seed0.json").read_text())
    assert [p["real_steps"] for p in sac_true["points"]] == [32, 64]
    assert sac_true["rows"][0]["real_steps"] == 64 and sac_true["curve_goals"] == 1  # at most --goals
    first = capsys.readouterr().out
    assert "| SAC on the true sim (64 real steps) | **" in first  # its own seeds' row, not docs/compare_agents.csv's
    assert "docs/compare_agents.csv" not in first
    study.main(argv)
    assert capsys.readouterr().out == first and (tmp_path / "main_seed0.json").read_text() == cached


def test_policy_study_tiny_adaptation_from_the_policys_own_episodes(tmp_path):
    """``--adapt --adapt-source policy --adapt-branch``: the nominal policy's noisy episodes on the new
    cloth feed the refit and the branches; K counts them."""
    study = load_script("policy_study")
    argv = ["--seeds", "0", "--goals", "1", "--episodes", "1", "--ppo-steps", "0", "--policy-iterations", "1",
            "--no-ablations", "--branch-fraction", "0", "--adapt", "--adapt-variants", "heavier",
            "--adapt-episodes", "1", "--adapt-source", "policy", "--adapt-data", "all", "--adapt-branch", "0.5",
            "--out-dir", str(tmp_path)]
    study.main(argv)
    variants = __import__("json").loads((tmp_path / "adapt_seed0.json").read_text())["variants"]
    assert [v["variant"] for v in variants] == [ps.VARIANTS["heavier"][0]]
    assert variants[0]["K"] == 2 and variants[0]["K_real_steps"] == 2 * 20
    assert 0.0 <= variants[0]["after"] <= 1.0


def test_policy_study_tiny_adaptation_through_the_loop_on_the_new_cloth(tmp_path):
    """``--adapt-loop``: the model-based loop runs on the new cloth (its checkpoint's episodes are that
    cloth's), K counts the episodes its last model was fitted on, and the loop's evaluations are in the
    true steps."""
    study = load_script("policy_study")
    argv = ["--seeds", "0", "--goals", "1", "--episodes", "1", "--ppo-steps", "0", "--policy-iterations", "1",
            "--no-ablations", "--branch-fraction", "0", "--adapt", "--adapt-variants", "smaller",
            "--adapt-episodes", "1", "--adapt-loop", "2", "--out-dir", str(tmp_path)]
    study.main(argv)
    variant = __import__("json").loads((tmp_path / "adapt_seed0.json").read_text())["variants"][0]
    assert variant["variant"] == ps.VARIANTS["smaller"][0]
    per_iter, evals = ps.MBRLConfig.episodes_per_iter, ps.MBRLConfig.eval_goals
    assert variant["K"] == 2 + per_iter and variant["K_real_steps"] == 20 * variant["K"]
    assert variant["all_true_steps"] == 20 * (2 + 2 * per_iter + 2 * evals)
    assert len(variant["loop_success"]) == 2  # the loop's own evaluation, per iteration
    import numpy as np

    from agents.loop.mbrl import load_checkpoint

    config, _, data, _ = load_checkpoint(tmp_path / "adapt_loop_smaller_seed0")
    assert config["cloth"] == {"side_length": 0.8} and config["seed"] == ps.ADAPT_SEED_OFFSET
    corners = data.Ys[0][0].reshape(-1, 3)[[56, 63]]
    assert abs(float(np.linalg.norm(corners[0] - corners[1])) - 0.8) < 0.02


def test_policy_study_on_another_cloth_uses_it_everywhere_and_guards_its_cache(tmp_path, monkeypatch, capsys):
    """``--cloth``: the main stage's data, every evaluation and the caption use that cloth; its out-dir
    records it and refuses to serve its cached results for another cloth (and a default-cloth cache to it)."""
    study = load_script("policy_study")
    seen = []
    collect, evaluate = ps._collect, ps._evaluate
    monkeypatch.setattr(ps, "_collect", lambda *a, **k: seen.append(("collect", a[2])) or collect(*a, **k))
    monkeypatch.setattr(ps, "_evaluate", lambda *a, **k: seen.append(("evaluate", k.get("cloth"))) or evaluate(*a, **k))
    argv = ["--seeds", "0", "--goals", "1", "--episodes", "1", "--ppo-steps", "0", "--policy-iterations", "1",
            "--no-ablations", "--branch-fraction", "0", "--out-dir", str(tmp_path / "small")]
    study.main(argv + ["--cloth", "side_length=0.8"])
    assert seen and all(cloth == {"side_length": 0.8} for _, cloth in seen)
    assert {kind for kind, _ in seen} == {"collect", "evaluate"}
    report = capsys.readouterr().out
    assert "on the cloth `ClothConfig(side_length=0.8)`" in report
    assert "docs/compare_agents.csv" not in report  # that SAC run is on the default cloth
    with pytest.raises(ValueError, match="holds results for the cloth"):
        study.main(argv)  # the default cloth from the smaller cloth's cache
    (tmp_path / "default").mkdir()
    (tmp_path / "default" / "main_seed0.json").write_text("{}")
    with pytest.raises(ValueError, match="holds results for the cloth default"):
        study.main(argv[:-1] + [str(tmp_path / "default"), "--cloth", "side_length=0.8"])
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        study.parse_args(["--cloth", "side_length=0.8", "--sac-true"])
    assert exit_info.value.code == 2
    assert "argument --cloth: applies to the main stage and --curve only; drop --sac-true" in capsys.readouterr().err

def test_a_script_writing_to_a_log_draws_no_progress_bar():
    """Bars are for terminals: with stderr redirected (a pipe here, a log file in CI) the log stays readable."""
    script = Path(__file__).resolve().parents[1] / "scripts" / "bench_env.py"
    result = subprocess.run([sys.executable, str(script), "--ratios-only", "--ratio-steps", "20", "--repeats", "1"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "| cloth |" in result.stdout
    assert "it/s" not in result.stderr and "\r" not in result.stderr, result.stderr[-500:]
