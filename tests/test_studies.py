"""Studies as package code: the every-seed study of the checked recipe, its cache and its report."""

from __future__ import annotations

import csv

import pytest

from agents.studies import every_seed
from agents.studies.every_seed import EverySeedConfig, report_every_seed, run_every_seed, write_every_seed

TINY_RECIPE = {"episodes": 1, "latent_dims": (3,), "check_episodes": 1, "refits": 1, "max_iter": 10,
               "policy": {"iterations": 2, "batch_size": 8, "eval_goals": 4, "eval_every": 1}}


def test_every_seed_reports_each_seed_with_its_verdict_and_real_steps_and_reads_its_cache(tmp_path, monkeypatch):
    config = EverySeedConfig(seeds=(0, 3), goals=2, recipe=TINY_RECIPE, out_dir=tmp_path)
    result = run_every_seed(config)
    assert [row["seed"] for row in result.rows] == [0, 3]
    for row in result.rows:
        # 1 + 1 fitted episodes of 20 steps, then one 20-step check episode per candidate (d = 3, one refit)
        assert row["real_steps"] == row["data_real_steps"] + sum(a["real_steps"] for a in row["attempts"])
        assert row["data_real_steps"] == 40 and row["status"] in ("passed", "failed")
    text = report_every_seed(result)
    assert "| 0 |" in text and "| 3 |" in text and "Real steps per seed" in text
    # a tiny policy never succeeds: both seeds fail, and the report says they were flagged
    if all(row["final_success"] < every_seed.UNTRUSTED for row in result.rows):
        assert "every one of them was flagged" in text and "**FAILED**" in text

    def no_run(*args, **kwargs):
        raise AssertionError("the cached study must not run the recipe again")

    monkeypatch.setattr(every_seed, "run_recipe", no_run)
    assert report_every_seed(run_every_seed(config)) == text
    md, csv_path, png = write_every_seed(result, tmp_path / "table")
    with open(csv_path) as handle:
        assert [int(r["seed"]) for r in csv.DictReader(handle)] == [0, 3]
    assert png.stat().st_size > 0 and md.read_text() == text


def test_every_seed_config_refuses_bad_settings_naming_them(tmp_path):
    for kwargs, field in (({"seeds": ()}, "seeds"), ({"seeds": (1, 1)}, "seeds"), ({"goals": 0}, "goals"),
                          ({"recipe": {"seed": 2}}, "recipe"), ({"recipe": {"check_episodes": 0}}, "check_episodes"),
                          ({"workers": 0}, "workers")):
        with pytest.raises(ValueError, match=field):
            EverySeedConfig(out_dir=tmp_path, **kwargs)


def test_adaptation_puts_each_cloth_beside_its_from_scratch_ceiling(tmp_path):
    from agents.studies.adaptation import (
        ADAPT_SEED_OFFSET,
        AdaptationConfig,
        report_adaptation,
        run_adaptation,
        write_adaptation,
    )

    tiny = {key: value for key, value in TINY_RECIPE.items() if key != "episodes"}
    config = AdaptationConfig(seeds=(0,), variants=("smaller",), goals=1, out_dir=tmp_path,
                              adapted={**tiny, "episodes": 1}, ceiling={**tiny, "episodes": 2})
    result = run_adaptation(config)
    adapted, ceiling = result.studies["smaller"]["adapted"], result.studies["smaller"]["ceiling"]
    assert adapted.rows[0]["seed"] == ceiling.rows[0]["seed"] == ADAPT_SEED_OFFSET
    assert (adapted.rows[0]["data_real_steps"], ceiling.rows[0]["data_real_steps"]) == (40, 80)
    assert adapted.config.recipe_config(0).cloth == {"side_length": 0.8}
    text = report_adaptation(result)
    assert "smaller (side 0.8 m, −20 %)" in text and "| cloth | ceiling" in text
    row = next(line for line in text.splitlines() if line.startswith("| smaller"))
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    assert cells[2] == str(ceiling.rows[0]["real_steps"]) and cells[4].startswith(str(adapted.rows[0]["real_steps"]))
    written = write_adaptation(result, tmp_path / "docs" / "adapt.v2")  # ".md" appended to the name
    assert written == tmp_path / "docs" / "adapt.v2.md" and written.read_text(encoding="utf-8") == text
    with pytest.raises(ValueError, match="variants"):
        AdaptationConfig(variants=("nosuch",), out_dir=tmp_path)


def test_loop_study_reports_the_deployed_success_per_iteration_and_the_largest_drop(tmp_path, monkeypatch):
    from agents.studies import loop as loop_study

    def fake_log(config, folder, resume, progress):
        rows = [(0, 0.5, 0.5, 0), (1, 0.9, 0.9, 1), (2, 0.9, 0.2, 1)]
        return [{"iteration": it, "success_rate": s, "candidate_success_rate": c, "deployed_iteration": d,
                 "all_true_steps": 100 * (it + 1)} for it, s, c, d in rows]

    monkeypatch.setattr(loop_study, "run_mbrl", fake_log)
    result = loop_study.run_loop_study(loop_study.LoopStudyConfig(seeds=(4,), out_dir=tmp_path))
    assert loop_study.largest_drop(result.logs[0]["log"]) == 0.0
    assert loop_study.largest_drop([{"success_rate": 0.9}, {"success_rate": 0.6}]) == pytest.approx(0.3)
    text = loop_study.report_loop_study(result)
    assert "| 4 | 0.50 (0.50) | 0.90 (0.90) | 0.90 (0.20) ← 1 | 0.00 | 300 |" in text
    with pytest.raises(ValueError, match="loop"):
        loop_study.LoopStudyConfig(loop={"seed": 1}, out_dir=tmp_path)


def test_a_cached_result_of_other_settings_is_refused_naming_the_file(tmp_path):
    from agents.studies.cache import cached

    assert cached(tmp_path, "stage", 1, lambda: {"value": 1}, {"goals": 50})["value"] == 1
    assert cached(tmp_path, "stage", 1, lambda: {"value": 2}, {"goals": 50})["value"] == 1  # read, not recomputed
    with pytest.raises(ValueError, match="stage_seed1.json was computed with other settings"):
        cached(tmp_path, "stage", 1, lambda: {"value": 3}, {"goals": 20})
