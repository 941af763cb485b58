"""agents.paper.reference_gap (issue #29's experiment): the variants move one factor at a time, and a
tiny run on a release-layout folder gives one row per (range, seed, variant) and the Markdown tables."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from agents.paper.reference_gap import FACTORS, GapConfig, report_markdown, run_reference_gap, variants
from cgpdm.benchmarks import lifted_cloth_sequences
from cgpdm.presets import PRESETS, REFERENCE
from cloth_gym.data import ClothDataset, export_csv

_FIELD = {"init": "init", "floors": "noise_std_floors", "balance": "balance", "optimiser": "fit"}


def _settings(preset: object) -> dict[str, object]:
    fields = asdict(preset)  # type: ignore[call-overload]
    return {k: fields[k] for k in _FIELD.values()}


def test_each_ablation_moves_exactly_its_factor() -> None:
    by_name = {v.name: v for v in variants()}
    default, reference = _settings(PRESETS["default"]), _settings(REFERENCE)
    assert {k for k in default if default[k] != reference[k]} == set(_FIELD.values())  # every factor differs
    for factor in FACTORS:
        key = _FIELD[factor]
        plus, minus = _settings(by_name[f"default+{factor}"].preset), _settings(by_name[f"reference-{factor}"].preset)
        assert plus == {**default, key: reference[key]}
        assert minus == {**reference, key: default[key]}
    assert by_name["default start=encode"].start == "encode" and by_name["reference"].start == "x0"


def _release_folder(root: Path) -> None:
    Ys, Us, _ = lifted_cloth_sequences(5, 10, 0)  # D = 192: an 8 × 8 "mesh"
    U = np.stack([np.concatenate([np.zeros((len(u) + 1, 1)), np.vstack([u, u[-1:]])], axis=1) for u in Us])
    dataset = ClothDataset(Y=np.stack(Ys), U=0.01 * U, gamma=np.zeros(5), f_y=np.full(5, 0.4), f_z=np.full(5, 0.4),
                           unstable=np.zeros(5, bool), range_deg=60.0, seed=0, config={"source": "test"})
    export_csv(dataset, root)


def test_a_tiny_run_on_a_release_layout_folder(tmp_path: Path) -> None:
    _release_folder(tmp_path)
    names = ("default", "reference", "reference-init")
    config = GapConfig(ranges=(60.0,), seeds=(0, 1), n_train=3, n_test=2, data_dir=tmp_path, max_iter=3,
                       variant_names=names)
    rows = run_reference_gap(config)
    assert [(r.seed, r.variant) for r in rows] == [(s, n) for s in (0, 1) for n in names]
    for row in rows:
        assert np.isfinite([row.test_error, row.train_error, row.objective_balance1]).all()
    reference = next(r for r in rows if r.variant == "reference")
    assert reference.iterations == 26 and reference.lbfgs_iterations <= 520
    assert next(r for r in rows if r.variant == "default").iterations <= 3
    text = report_markdown(rows, config, "python scripts/reference_gap.py --tiny")
    assert "## Held-out open-loop error [m]" in text and "| reference | 1.00× | 1.00× |" in text
    assert "`python scripts/reference_gap.py --tiny`" in text
    with pytest.raises(ValueError, match="unknown variant"):
        GapConfig(variant_names=("nope",))
