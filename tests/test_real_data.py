"""The authors' data release through the library and reproduce_paper --data-dir (issue 15, part 1).

The data is written the way real exports are: the authors' CSV layout (no manifest), ΔX carrying
float round-off of 1e-17 … 1e-9 m, starts that differ by millimetres, and extra files in the folders.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import ClothModel
from cgpdm.baselines import PCALinear
from cloth_gym.data import DX_ABS_TOL_M, ClothDataset, export_csv, load_csv_ranges, select_yz
from tests.test_defect_classes import episodes
from tests.test_scripts import load_script


def release(root, n: int = 8, T: int = 12, dx_noise: float = 1e-9, start_mm: float = 4.5, ranges=(30.0,),
            seed: int = 0):
    """A release in the authors' layout under ``root``: per R, ``n`` trajectories [T+1, 192] with
    (ΔX, ΔY, ΔZ) controls, ΔX round-off up to ``dx_noise`` m, starts up to ``start_mm`` apart, no
    manifest, and a README, an OS metadata file and a notes folder next to the sample files."""
    for k, r in enumerate(ranges):
        Ys, Us = episodes(n, T, seed=seed + k, start_mm=start_mm)
        rng = np.random.default_rng(seed + 100 + k)
        U = np.stack([np.c_[rng.uniform(-1, 1, len(u) + 1) * dx_noise, np.r_[u, np.zeros((1, 2))]] for u in Us])
        ds = ClothDataset(Y=np.stack(Ys), U=U, gamma=np.full(n, np.nan), f_y=np.full(n, np.nan),
                          f_z=np.full(n, np.nan), unstable=np.zeros(n, bool), range_deg=r)
        folder = export_csv(ds, root)
        (folder / "manifest.json").unlink()  # the authors' release has none
        (folder / "README.txt").write_text("8x8 cloth, recorded 2023\n")
        (folder / ".DS_Store").write_bytes(b"\x00\x01binary")
        (folder / "notes").mkdir()
    (root / "LICENSE").write_text("CC-BY\n")
    return root


# ----------------------------------------------------------------------------- ΔX round-off


@settings(max_examples=60, deadline=None)
@given(exponent=st.floats(-17, -9), sign=st.sampled_from([-1.0, 1.0]), step=st.integers(0, 9),
       scale=st.floats(0.0, 0.2))
def test_select_yz_treats_round_off_as_zero(exponent, sign, step, scale):
    U = np.zeros((2, 10, 3))
    U[..., 1:] = scale * np.linspace(-1, 1, 20).reshape(1, 10, 2)
    U[1, step, 0] = sign * 10.0 ** exponent
    np.testing.assert_array_equal(select_yz(U), U[..., 1:])  # the accepted result is exactly (ΔY, ΔZ)


@settings(max_examples=60, deadline=None)
@given(value=st.floats(2 * DX_ABS_TOL_M, 0.5) | st.sampled_from([np.nan, np.inf]),
       trajectory=st.integers(0, 2), step=st.integers(0, 4))
def test_select_yz_refuses_a_real_dx_naming_where_and_what(value, trajectory, step):
    U = np.zeros((3, 5, 3))
    U[..., 1:] = 0.001  # the relative tolerance is then 1e-9 m, below the absolute one
    U[trajectory, step, 0] = value
    files = [f"8x8_rng_swing_30_deg/input_samples_rng_swing_{p}.csv" for p in range(3)]
    with pytest.raises(ValueError, match=rf"trajectory {trajectory}, step {step} "
                                         rf"\(8x8_rng_swing_30_deg/input_samples_rng_swing_{trajectory}\.csv\): ΔX = "):
        select_yz(U, files)


def test_select_yz_tolerance_scales_with_the_control_magnitude():
    U = np.zeros((1, 3, 3))
    U[0, :, 1] = 0.1  # m per step: tolerance 1e-7 m
    U[0, 1, 0] = 5e-8
    np.testing.assert_array_equal(select_yz(U), U[..., 1:])
    U[0, 1, 0] = 2e-7
    with pytest.raises(ValueError, match=r"ΔX = 2e-07 m \(tolerance 1e-07 m"):
        select_yz(U)


def test_release_with_round_off_and_extra_files_loads_with_yz_controls(tmp_path):
    root = release(tmp_path, dx_noise=1e-9)
    datasets = load_csv_ranges(root)
    assert list(datasets) == [30.0]
    yz = datasets[30.0].with_yz_controls()
    assert yz.U.shape == (8, 13, 2)
    np.testing.assert_array_equal(yz.U, datasets[30.0].U[..., 1:])


def test_release_with_a_real_dx_names_the_file_trajectory_and_value(tmp_path):
    root = release(tmp_path, dx_noise=1e-12)
    path = root / "8x8_rng_swing_30_deg" / "input_samples_rng_swing_3.csv"
    lines = path.read_text().splitlines()
    fields = lines[5].split(",")
    fields[0] = "0.0004"
    lines[5] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    dataset = load_csv_ranges(root)[30.0]
    with pytest.raises(ValueError, match=r"trajectory 3, step 5 \(.*input_samples_rng_swing_3\.csv\): ΔX = 0\.0004 m"):
        dataset.with_yz_controls()
    # a subset keeps naming the right file
    with pytest.raises(ValueError, match=r"trajectory 1, step 5 \(.*input_samples_rng_swing_3\.csv\)"):
        dataset.subset([2, 3]).with_yz_controls()


# ----------------------------------------------------------------------------- per-sequence starts


def test_cloth_model_fits_each_sequence_from_its_own_start():
    Ys, Us = episodes(6, 12, seed=1, start_mm=4.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "different held-edge positions" warning from the fit
        model = ClothModel(PCALinear(latent_dim=2)).fit(Ys, Us)
    starts = np.stack([model.held_edge_of(Y[0]) for Y in Ys])
    np.testing.assert_array_equal(model.train_starts, starts)
    assert 1e-3 < model.ee0_spread < 0.01
    # each sequence from its own start: the held corners come out exactly on its recorded path
    for Y, U in zip(Ys, Us):
        Y_hat = model.predict(U, ee0=model.held_edge_of(Y[0]))
        np.testing.assert_allclose(model.held_edge_of(Y_hat), model.held_edge_of(Y), atol=1e-12)
    batch = model.rollout(np.stack(Us), ee0=starts)
    np.testing.assert_allclose(batch.ee[:, 0], starts, atol=0)
    for b in range(len(Ys)):
        np.testing.assert_array_equal(batch.Y[b], model.predict(Us[b], ee0=starts[b]))
    with pytest.warns(UserWarning, match="different held-edge positions"):  # relying on the mean start
        model.predict(Us[0])


def test_sweep_starts_each_test_trajectory_at_its_own_held_edge():
    from agents.paper.experiments import _rollout

    Ys, Us = episodes(6, 12, seed=2, start_mm=3.0)
    model = ClothModel(PCALinear(latent_dim=2)).fit(Ys[:4], Us[:4])
    X, Y = _rollout(model, np.stack(Us[4:]), np.stack([y[0] for y in Ys[4:]]))
    np.testing.assert_allclose(model.held_edge_of(Y[:, 0]), model.held_edge_of(np.stack([y[0] for y in Ys[4:]])),
                               atol=1e-15)
    same = episodes(6, 12, seed=2, start_mm=0.0)  # identical starts: the model's ee0, bit for bit as before
    model = ClothModel(PCALinear(latent_dim=2)).fit(same[0][:4], same[1][:4])
    _, Y = _rollout(model, np.stack(same[1][4:]), np.stack([y[0] for y in same[0][4:]]))
    np.testing.assert_array_equal(Y, model.rollout(np.stack(same[1][4:])).Y)


# ----------------------------------------------------------------------------- the script on the release


def test_reproduce_paper_runs_on_the_release_layout(tmp_path, capsys):
    root = release(tmp_path / "release", n=6, dx_noise=1e-9, start_mm=4.5)
    out = tmp_path / "out"
    reproduce = load_script("reproduce_paper")
    code = reproduce.main(["--quick", "--data-dir", str(root), "--ranges", "30", "--sizes", "3", "--draws", "1",
                           "--n-test", "2", "--max-iter", "2", "--models", "pca_linear", "--no-mocap",
                           "--workers", "1", "--no-progress", "--out", str(out)])
    assert code == 0
    assert (out / "table.md").is_file() and (out / "boxplot_sim.png").is_file()
    assert "authors' CSV layout" in (out / "table.md").read_text()
    assert sorted(p.name for p in (root / "8x8_rng_swing_30_deg").iterdir() if not p.name.endswith(".csv")) == \
        [".DS_Store", "README.txt", "notes"]  # nothing written into the release
