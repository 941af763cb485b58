"""Datasets: oscillation law, CSV layout of the authors, .npz format, collection, frame plots."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cloth_gym.controls import (
    OscillationParams,
    OscillationPolicy,
    oscillation_controls,
    sample_oscillation_params,
)
from cloth_gym.data import (
    ClothDataset,
    collect_datasets,
    csv_folder_name,
    export_csv,
    load_csv,
    load_csv_ranges,
    load_dataset,
    load_dataset_dir,
    npz_filename,
    response_statistics,
    rollout_oscillation,
    save_dataset,
    select_yz,
)
from cloth_gym.plotting import plot_mesh_frames
from cloth_gym.sim import ClothSim

N_SIDE = 8
D = 3 * N_SIDE * N_SIDE


def synthetic_dataset(n_traj: int = 3, n_states: int = 6, range_deg: float = 60.0, seed: int = 0) -> ClothDataset:
    """Random values over many magnitudes (exercises exact float formatting), E = 2."""
    rng = np.random.default_rng(seed)
    scale = 10.0 ** rng.integers(-8, 3, size=(n_traj, n_states, D))
    return ClothDataset(
        Y=rng.standard_normal((n_traj, n_states, D)) * scale,
        U=rng.uniform(-0.1, 0.1, (n_traj, n_states, 2)),
        gamma=rng.uniform(-0.5, 0.5, n_traj), f_y=rng.uniform(0.3, 0.6, n_traj), f_z=rng.uniform(0.3, 0.6, n_traj),
        unstable=np.array([False, True, False][:n_traj]), range_deg=range_deg, seed=seed,
        config={"source": "test", "cloth": {"mass": 0.3, "initial_ee_position": [0.0, 0.0, 1.5]}},
    )


def rest_mesh() -> np.ndarray:
    """[D] flat 8×8 mesh in the X–Z plane, held edge at Z = 1.5, node k = row k // 8 from the bottom."""
    nodes = np.zeros((N_SIDE * N_SIDE, 3))
    nodes[:, 0] = np.tile(np.linspace(-0.5, 0.5, N_SIDE), N_SIDE)
    nodes[:, 2] = np.repeat(np.linspace(0.5, 1.5, N_SIDE), N_SIDE)
    return nodes.reshape(-1)


def write_csv(path: Path, rows: list[list[float]] | list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [r if isinstance(r, str) else ",".join(f"{v:.18e}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def write_pair(folder: Path, index: int, n_rows: int, n_state_cols: int = D, n_input_cols: int = 3) -> None:
    rng = np.random.default_rng(index)
    write_csv(folder / f"state_samples_rng_swing_{index}.csv", rng.standard_normal((n_rows, n_state_cols)).tolist())
    write_csv(folder / f"input_samples_rng_swing_{index}.csv", rng.standard_normal((n_rows, n_input_cols)).tolist())


# --- oscillation law (cloth_gym.controls) ------------------------------------------------------


def test_oscillation_first_control_is_amplitude_times_direction():
    params = OscillationParams(gamma=0.4, f_y=0.35, f_z=0.55)
    U = oscillation_controls(params, 101, dt=0.05, amplitude=0.1)
    assert U.shape == (101, 2)
    np.testing.assert_allclose(U[0], 0.1 * np.array([np.cos(0.4), np.sin(0.4)]), rtol=0, atol=1e-15)
    # Each axis oscillates with its own frequency: after one period along Y, ΔY repeats u_0's ΔY.
    t = np.arange(101) * 0.05
    np.testing.assert_allclose(U[:, 0], 0.1 * np.cos(0.4) * np.cos(2 * np.pi * 0.35 * t), atol=1e-15)
    np.testing.assert_allclose(U[:, 1], 0.1 * np.sin(0.4) * np.cos(2 * np.pi * 0.55 * t), atol=1e-15)


@pytest.mark.parametrize("range_deg", [30.0, 60.0, 90.0, 120.0])
def test_oscillation_params_cover_their_ranges_and_bound_the_controls(range_deg):
    rng = np.random.default_rng(1)
    draws = [sample_oscillation_params(rng, range_deg) for _ in range(2000)]
    gammas = np.array([p.gamma for p in draws])
    freqs = np.array([[p.f_y, p.f_z] for p in draws])
    half = np.deg2rad(range_deg) / 2
    assert np.all(np.abs(gammas) <= half)
    # 2000 uniform draws reach within 1% of both ends (miss probability ~ 2 · 0.995^2000 ≈ 1e-4).
    assert gammas.min() < -0.98 * half and gammas.max() > 0.98 * half
    assert np.all((freqs >= 0.3) & (freqs <= 0.6))
    assert freqs.min() < 0.31 and freqs.max() > 0.59
    U = np.concatenate([oscillation_controls(p, 101, amplitude=0.1) for p in draws[:200]])
    assert np.all(np.abs(U) <= 0.1 + 1e-15)
    assert np.all(np.linalg.norm(U, axis=1) <= 0.1 + 1e-15)


def test_oscillation_sampling_is_seeded_and_validated():
    a = sample_oscillation_params(np.random.default_rng(5), 90.0)
    b = sample_oscillation_params(np.random.default_rng(5), 90.0)
    assert a == b
    with pytest.raises(ValueError, match="range_deg"):
        sample_oscillation_params(np.random.default_rng(0), -10.0)


def test_oscillation_policy_matches_the_control_sequence():
    params = OscillationParams(gamma=-0.3, f_y=0.5, f_z=0.42)
    policy = OscillationPolicy(params, action_dim=3)
    actions = np.array([policy(None) for _ in range(20)])
    np.testing.assert_allclose(actions[:, 1:], oscillation_controls(params, 20), atol=1e-7)  # float32 output
    assert np.all(actions[:, 0] == 0)
    policy.reset()
    np.testing.assert_array_equal(policy(None), actions[0])


# --- CSV layout of the authors ------------------------------------------------------------------


def test_csv_round_trip_is_exact(tmp_path):
    dataset = synthetic_dataset()
    folder = export_csv(dataset, tmp_path)
    assert folder == tmp_path / "8x8_rng_swing_60_deg" == tmp_path / csv_folder_name(60.0)
    expected = {f"{kind}_samples_rng_swing_{i}.csv" for kind in ("state", "input") for i in range(3)}
    assert {p.name for p in folder.iterdir()} == expected | {"manifest.json"}
    assert [p.name for p in tmp_path.iterdir()] == [folder.name]  # no staging folder left behind
    loaded = load_csv(folder)
    assert loaded.range_deg == 60.0 and loaded.n_trajectories == 3 and loaded.control_dim == 3
    np.testing.assert_array_equal(loaded.Y, dataset.Y)  # repr is exact, not merely close
    np.testing.assert_array_equal(loaded.U[..., 0], 0.0)
    np.testing.assert_array_equal(loaded.with_yz_controls().U, dataset.U)
    assert np.all(np.isnan(loaded.gamma)) and not loaded.unstable.any() and loaded.seed is None


def test_load_hand_written_authors_folder(tmp_path):
    """Files written like numpy.savetxt(delimiter=','), with a header, spaces, CRLF and blank lines."""
    folder = tmp_path / "2x2_rng_swing_45_deg"
    folder.mkdir()
    (folder / "state_samples_rng_swing_0.csv").write_text(
        "x0,y0,z0,x1,y1,z1,x2,y2,z2,x3,y3,z3\r\n"
        "-5.0e-01, 0.0, 0.0, 5.0e-01,0,0, -0.5,0,1.0, 0.5,0,1\r\n"
        "-0.5,0.125,0,0.5,0.125,0,-0.5,0.1,1,0.5,0.1,1\r\n\r\n\n"
    )
    (folder / "input_samples_rng_swing_0.csv").write_text("0.0,1.0e-01,0.0\n0,-0.0625,0.03125\n")
    (folder / "notes.txt").write_text("unrelated files are ignored")
    dataset = load_csv(folder)
    assert dataset.range_deg == 45.0 and dataset.n_side == 2
    np.testing.assert_array_equal(
        dataset.meshes()[0, 1], [[-0.5, 0.125, 0], [0.5, 0.125, 0], [-0.5, 0.1, 1], [0.5, 0.1, 1]]
    )
    np.testing.assert_array_equal(dataset.U[0], [[0, 0.1, 0], [0, -0.0625, 0.03125]])
    np.testing.assert_array_equal(select_yz(dataset.U)[0, 1], [-0.0625, 0.03125])


def test_load_csv_ranges_reads_every_range_folder(tmp_path):
    for range_deg in (90.0, 30.0):
        export_csv(synthetic_dataset(n_traj=2, range_deg=range_deg), tmp_path)
    (tmp_path / "other_folder").mkdir()
    datasets = load_csv_ranges(tmp_path)
    assert list(datasets) == [30.0, 90.0]
    assert datasets[30.0].Y.shape == (2, 6, D)


@pytest.mark.parametrize(
    "breakage, message",
    [
        (lambda f: write_pair(f, 1, 4, n_state_cols=D + 1), r"state_samples_rng_swing_1\.csv, line 1: 193 columns, expected 192"),
        (lambda f: write_pair(f, 1, 4, n_input_cols=2), r"input_samples_rng_swing_1\.csv, line 1: 2 columns, expected 3"),
        (lambda f: (f / "input_samples_rng_swing_1.csv").unlink(), r"missing partner file\(s\) input_samples_rng_swing_1\.csv"),
        (lambda f: (f / "state_samples_rng_swing_0.csv").unlink(), r"missing partner file\(s\) state_samples_rng_swing_0\.csv"),
        (lambda f: write_pair(f, 3, 4), r"without gaps; missing \[2\]"),
        (lambda f: write_csv(f / "input_samples_rng_swing_1.csv", [[0, 0, 0]] * 3), r"has 4 rows but its partner input_samples_rng_swing_1\.csv has 3"),
        (lambda f: write_pair(f, 1, 5), r"state_samples_rng_swing_1\.csv has 5 rows but state_samples_rng_swing_0\.csv has 4"),
        (lambda f: write_csv(f / "input_samples_rng_swing_0.csv", [[0, 0, 0], "0,nan,0", [0, 0, 0], [0, 0, 0]]), r"input_samples_rng_swing_0\.csv, line 2, column 2: 'nan' is not a finite number"),
        (lambda f: write_csv(f / "input_samples_rng_swing_0.csv", [[0, 0, 0], [0, 0, 0], "0,0,oops", [0, 0, 0]]), r"line 3, column 3: 'oops' is not a finite number"),
        (lambda f: write_csv(f / "input_samples_rng_swing_0.csv", ["", "  "]), r"input_samples_rng_swing_0\.csv: no data rows"),
    ],
    ids=["extra-column", "missing-column", "missing-input", "missing-state", "index-gap", "row-mismatch",
         "length-mismatch", "nan", "non-numeric", "empty"],
)
def test_load_csv_rejects_broken_folders_with_a_clear_error(tmp_path, breakage, message):
    folder = tmp_path / "8x8_rng_swing_30_deg"
    for index in range(2):
        write_pair(folder, index, 4)
    load_csv(folder)  # intact folder loads
    breakage(folder)
    with pytest.raises(ValueError, match=message):
        load_csv(folder)


@pytest.mark.parametrize("name", ["8x8_rng_swing_30", "8x7_rng_swing_30_deg", "swing_30_deg", "8x8_rng_swing_-30_deg"])
def test_load_csv_rejects_wrong_folder_names(tmp_path, name):
    write_pair(tmp_path / name, 0, 3)
    with pytest.raises(ValueError, match="does not follow the authors' layout"):
        load_csv(tmp_path / name)


def test_load_csv_missing_or_empty_folder(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_csv(tmp_path / "8x8_rng_swing_30_deg")
    (tmp_path / "8x8_rng_swing_30_deg").mkdir()
    with pytest.raises(ValueError, match="holds no state_samples"):
        load_csv(tmp_path / "8x8_rng_swing_30_deg")


def test_export_csv_protects_and_replaces_existing_exports(tmp_path):
    export_csv(synthetic_dataset(n_traj=3), tmp_path)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        export_csv(synthetic_dataset(n_traj=2, seed=1), tmp_path)
    (tmp_path / "8x8_rng_swing_60_deg" / "notes.txt").write_text("kept")
    folder = export_csv(synthetic_dataset(n_traj=2, seed=1), tmp_path, overwrite=True)
    reloaded = load_csv(folder)  # the stale index 2 is gone, so no gap / orphan error
    np.testing.assert_array_equal(reloaded.Y, synthetic_dataset(n_traj=2, seed=1).Y)
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]  # no temporary files left
    assert [p.name for p in tmp_path.iterdir()] == [folder.name]  # nor staging / backup folders
    assert (folder / "notes.txt").read_text() == "kept"  # files that are not samples are carried over


def _mixed_folder(tmp_path: Path) -> Path:
    """An export whose input file 1 was replaced by another dataset's: what a half-done,
    file-by-file overwrite used to leave behind."""
    folder = export_csv(synthetic_dataset(n_traj=2, seed=0), tmp_path / "a")
    other = export_csv(synthetic_dataset(n_traj=2, seed=1), tmp_path / "b")
    (folder / "input_samples_rng_swing_1.csv").write_bytes((other / "input_samples_rng_swing_1.csv").read_bytes())
    return folder


def test_load_csv_refuses_a_mixed_export(tmp_path):
    with pytest.raises(ValueError, match=r"input_samples_rng_swing_1\.csv: size or SHA-256 differs .* incomplete or mixed"):
        load_csv(_mixed_folder(tmp_path))


@pytest.mark.parametrize(
    "breakage, message",
    [
        (lambda f: (f / "state_samples_rng_swing_1.csv").unlink() or (f / "input_samples_rng_swing_1.csv").unlink(),
         r"missing \['input_samples_rng_swing_1\.csv', 'state_samples_rng_swing_1\.csv'\]"),
        (lambda f: write_pair(f, 2, 6), r"not listed \['input_samples_rng_swing_2\.csv', 'state_samples_rng_swing_2\.csv'\]"),
        (lambda f: (f / "manifest.json").write_text("{not json"), r"manifest\.json: not a valid export manifest"),
        (lambda f: (f / "manifest.json").write_text('{"files": 3}'), r"manifest\.json: not a valid export manifest"),
        (lambda f: (f / "manifest.json").write_text('{"files": {}, "format": "x"}'), r"not a cloth_gym CSV export manifest"),
    ],
    ids=["trajectory-removed", "trajectory-added", "manifest-garbage", "manifest-shape", "manifest-foreign"],
)
def test_load_csv_checks_the_folder_against_its_manifest(tmp_path, breakage, message):
    folder = export_csv(synthetic_dataset(n_traj=2), tmp_path)
    breakage(folder)
    with pytest.raises(ValueError, match=message):
        load_csv(folder)


def test_deleting_the_manifest_loads_hand_edited_exports(tmp_path):
    folder = _mixed_folder(tmp_path)
    (folder / "manifest.json").unlink()
    assert load_csv(folder).n_trajectories == 2  # as the authors' release: read as it is


def test_load_csv_names_the_leftover_of_an_interrupted_swap(tmp_path):
    folder = export_csv(synthetic_dataset(n_traj=2), tmp_path)
    folder.rename(tmp_path / f".{folder.name}.x1y2.old")  # killed between the two renames
    with pytest.raises(FileNotFoundError, match=r"interrupted export left its previous content in \['\.8x8_rng_swing_60_deg\.x1y2\.old'\]"):
        load_csv(folder)


# --- .npz format -------------------------------------------------------------------------------


def test_npz_round_trip_keeps_every_field(tmp_path):
    dataset = synthetic_dataset()
    path = save_dataset(dataset, tmp_path / npz_filename(60.0))
    assert path.name == "8x8_rng_swing_60_deg.npz"
    loaded = load_dataset(path)
    for key in ("Y", "U", "gamma", "f_y", "f_z", "unstable"):
        np.testing.assert_array_equal(getattr(loaded, key), getattr(dataset, key))
        assert getattr(loaded, key).dtype == getattr(dataset, key).dtype
    assert (loaded.range_deg, loaded.seed, loaded.config) == (60.0, 0, dataset.config)
    assert load_dataset_dir(tmp_path)[60.0].n_trajectories == 3
    np.testing.assert_array_equal(loaded.stable().Y, dataset.Y[[0, 2]])  # trajectory 1 is flagged unstable
    unseeded = dataclasses.replace(dataset, seed=None)
    assert load_dataset(save_dataset(unseeded, tmp_path / "x.npz")).seed is None


def test_load_dataset_rejects_corrupt_and_foreign_files(tmp_path):
    path = save_dataset(synthetic_dataset(), tmp_path / "good.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ValueError, match=r"truncated\.npz: not a readable \.npz file"):
        load_dataset(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip archive" * 10)
    with pytest.raises(ValueError, match=r"garbage\.npz: not a readable \.npz file"):
        load_dataset(garbage)
    single = tmp_path / "single.npz"
    with open(single, "wb") as handle:
        np.save(handle, np.zeros(3))  # an .npy under an .npz name
    with pytest.raises(ValueError, match=r"single\.npz: not a readable \.npz file \(holds a single ndarray"):
        load_dataset(single)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, a=np.zeros(3))
    with pytest.raises(ValueError, match=r"foreign\.npz: not a cloth dataset, missing keys \['format_version'"):
        load_dataset(foreign)
    with pytest.raises(FileNotFoundError):
        load_dataset(tmp_path / "absent.npz")


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("Y", np.zeros((3, 6, 190)), r"Y: mesh dimension must be 3·n_side²"),
        ("U", np.zeros((3, 5, 2)), r"U must be an array \[P=3, N=6, E in \(2, 3\)\]"),
        ("gamma", np.zeros(4), r"gamma must be an array \[P=3\]"),
        ("unstable", np.zeros(3), r"unstable must be bool"),
        ("format_version", np.int64(99), r"format_version 99 is not supported"),
        ("format_version", np.float64(1.0), r"format_version 1.0 is not supported"),
        ("config_json", np.array("{not json"), r"config_json is not valid JSON"),
        ("config_json", np.array("[1, 2]"), r"config_json must hold a JSON object, got a JSON list"),
        ("config_json", np.array("3"), r"config_json must hold a JSON object, got a JSON int"),
        ("config_json", np.float64(3.0), r"config_json must be a JSON string"),
        ("seed", np.float64(np.nan), r"seed must be an integer scalar >= 0, or -1 if unknown"),
        ("seed", np.float64(3.0), r"seed must be an integer scalar"),
        ("seed", np.bool_(True), r"seed must be an integer scalar"),
        ("seed", np.int64(-5), r"seed must be an integer scalar >= 0, or -1"),
        ("seed", np.zeros(2, dtype=np.int64), r"seed must be a scalar, got shape \(2,\)"),
        ("range_deg", np.float64(np.nan), r"range_deg must be a finite real scalar >= 0"),
        ("range_deg", np.array("30"), r"range_deg must be a finite real scalar >= 0"),
        ("range_deg", np.complex128(30), r"range_deg must be a finite real scalar"),
        ("Y", np.zeros((3, 6, 192), dtype=np.float16), r"Y must be float64 \(or float32\), got float16"),
        ("U", np.zeros((3, 6, 2), dtype=np.complex128), r"U must be float64 \(or float32\), got complex128"),
        ("gamma", np.zeros(3, dtype=np.int64), r"gamma must be float64 \(or float32\), got int64"),
        ("Y", np.zeros((3, 6 * 192)), r"Y must be an array \[P, N, D\], got shape \(3, 1152\)"),
        ("f_y", np.zeros((3, 1)), r"f_y must be an array \[P=3\], got shape \(3, 1\)"),
        ("Y", np.array("not an array"), r"Y must be float64 \(or float32\), got <U12"),
    ],
)
def test_load_dataset_validates_shapes_and_fields(tmp_path, key, value, message):
    path = save_dataset(synthetic_dataset(), tmp_path / "d.npz")
    with np.load(path) as npz:
        arrays = dict(npz)
    arrays[key] = value
    np.savez_compressed(tmp_path / "edited.npz", **arrays)
    with pytest.raises(ValueError, match=rf"edited\.npz: {message}"):
        load_dataset(tmp_path / "edited.npz")


def test_load_dataset_widens_float32_and_refuses_object_members(tmp_path):
    path = save_dataset(synthetic_dataset(), tmp_path / "d.npz")
    with np.load(path) as npz:
        arrays = dict(npz)
    arrays["Y"] = arrays["Y"].astype(np.float32)
    np.savez_compressed(tmp_path / "f32.npz", **arrays)
    loaded = load_dataset(tmp_path / "f32.npz")
    assert loaded.Y.dtype == np.float64
    np.testing.assert_array_equal(loaded.Y, arrays["Y"].astype(np.float64))
    arrays["U"] = np.empty((3, 6, 2), dtype=object)
    np.savez(tmp_path / "obj.npz", **arrays)  # savez pickles object arrays
    with pytest.raises(ValueError, match=r"obj\.npz: U cannot be read"):
        load_dataset(tmp_path / "obj.npz")


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"Y": np.zeros((2, 3, 192), dtype=np.complex128)}, "Y must be a float64"),
        ({"Y": np.zeros((2, 3, 192), dtype=np.float16)}, "Y must be a float64"),
        ({"range_deg": "30"}, "range_deg must be a finite angle"),
        ({"range_deg": float("nan")}, "range_deg must be a finite angle"),
        ({"seed": 1.5}, "seed must be None or an integer"),
        ({"seed": -1}, "seed must be None or an integer"),
        ({"config": [1, 2]}, "config must be a dict"),
    ],
)
def test_cloth_dataset_constructor_names_the_bad_field(changes, message):
    fields = dict(
        Y=np.zeros((2, 3, 192)), U=np.zeros((2, 3, 2)), gamma=np.zeros(2), f_y=np.zeros(2), f_z=np.zeros(2),
        unstable=np.zeros(2, dtype=bool), range_deg=30.0, seed=0, config={},
    )
    with pytest.raises(ValueError, match=message):
        ClothDataset(**{**fields, **changes})


def test_save_dataset_checks_its_arguments(tmp_path):
    with pytest.raises(TypeError, match="dataset must be a ClothDataset"):
        save_dataset({"Y": 1}, tmp_path / "d.npz")
    with pytest.raises(TypeError, match="path must be a path"):
        save_dataset(synthetic_dataset(), 3)
    with pytest.raises(ValueError, match="config must be JSON-serialisable"):
        save_dataset(dataclasses.replace(synthetic_dataset(), config={"x": object()}), tmp_path / "d.npz")
    with pytest.raises(ValueError, match="config must be JSON-serialisable"):
        save_dataset(dataclasses.replace(synthetic_dataset(), config={"x": float("nan")}), tmp_path / "d.npz")
    assert not list(tmp_path.iterdir())


def test_load_dataset_rejects_non_finite_meshes(tmp_path):
    path = save_dataset(synthetic_dataset(), tmp_path / "d.npz")
    with np.load(path) as npz:
        arrays = dict(npz)
    arrays["Y"][1, 2, 3] = np.inf
    np.savez_compressed(tmp_path / "edited.npz", **arrays)
    with pytest.raises(ValueError, match=r"edited\.npz: Y contains non-finite values"):
        load_dataset(tmp_path / "edited.npz")


def test_save_dataset_is_atomic(tmp_path, monkeypatch):
    path = save_dataset(synthetic_dataset(), tmp_path / "d.npz")
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", fail)
    with pytest.raises(RuntimeError):
        save_dataset(synthetic_dataset(seed=1), path)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["d.npz"]


def test_select_yz_refuses_to_drop_a_nonzero_dx():
    U = np.zeros((2, 4, 3))
    U[1, 2, 0] = 1e-3
    with pytest.raises(ValueError, match="non-zero ΔX"):
        select_yz(U)


def test_response_statistics_of_a_translated_rest_mesh():
    shift = np.zeros((5, D))
    shift[:, 1::3] = np.array([0.0, 0.2, -0.3, 0.1, 0.0])[:, None]  # rigid Y shifts of every node
    stats = response_statistics((rest_mesh() + shift)[None])
    np.testing.assert_allclose(stats["travel_y"], [0.5], atol=1e-12)
    np.testing.assert_allclose(stats["travel_z"], [0.0], atol=1e-12)
    np.testing.assert_allclose(stats["rise"], [0.0], atol=1e-12)
    swing = _synthetic_swing().reshape(21, -1)[None]  # free edge rises by 1 - cos(0.5) at the peak
    np.testing.assert_allclose(response_statistics(swing)["rise"], [1 - np.cos(0.5)], rtol=1e-6)


# --- collection with the simulator ------------------------------------------------------------


def test_collection_is_reproducible_and_independent_of_worker_count():
    kwargs = dict(n_trajectories=2, seed=7, n_steps=10, progress=False)
    serial = collect_datasets([30.0, 90.0], workers=1, **kwargs)
    parallel = collect_datasets([30.0, 90.0], workers=2, **kwargs)
    for range_deg in (30.0, 90.0):
        a, b = serial[range_deg], parallel[range_deg]
        for key in ("Y", "U", "gamma", "f_y", "f_z", "unstable"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
        assert a.Y.shape == (2, 11, D) and a.U.shape == (2, 11, 2) and a.config == b.config
        assert np.all(np.abs(a.gamma) <= np.deg2rad(range_deg) / 2)
    # Trajectory i of a range does not depend on how many trajectories are collected.
    more = collect_datasets([30.0], n_trajectories=3, seed=7, n_steps=10, workers=1, progress=False)[30.0]
    np.testing.assert_array_equal(more.Y[:2], serial[30.0].Y)
    other_seed = collect_datasets([30.0], n_trajectories=2, seed=8, n_steps=10, workers=1, progress=False)[30.0]
    assert not np.allclose(other_seed.gamma, serial[30.0].gamma)


def test_rollout_follows_the_trajectory_convention():
    """Y[0] is the rest mesh, U[t] moves the held edge between Y[t] and Y[t+1], U has N rows."""
    params = OscillationParams(gamma=0.5, f_y=0.4, f_z=0.5)
    sim = ClothSim()
    try:
        Y, U, unstable = rollout_oscillation(sim, params, n_steps=20)
        rest = sim.reset()
        held = list(sim.held_nodes)
    finally:
        sim.close()
    assert Y.shape == (21, D) and U.shape == (21, 2) and not unstable
    np.testing.assert_array_equal(U, oscillation_controls(params, 21))
    np.testing.assert_allclose(Y[0], rest.reshape(-1), atol=1e-9)
    nodes = Y.reshape(21, -1, 3)
    corner_travel = nodes[:, held, 1:].mean(axis=1) - nodes[0, held, 1:].mean(axis=0)  # (Y, Z) [21, 2]
    expected = np.vstack([np.zeros((1, 2)), np.cumsum(U[:-1], axis=0)])
    np.testing.assert_allclose(corner_travel, expected, atol=1e-3)  # corners track the hands within 1 mm


def test_collection_flags_unstable_trajectories_and_keeps_meshes_finite(tmp_path):
    # Every validated config is simulable, so the blow-up comes from the hands: 20 m jumps per
    # 0.05 s step (400 m/s) leave the cloth behind, which the sim flags as unstable.
    dataset = collect_datasets([60.0], n_trajectories=2, seed=0, n_steps=30, amplitude=20.0, workers=1,
                               progress=False)[60.0]
    assert dataset.unstable.all()
    assert np.all(np.isfinite(dataset.Y))
    np.testing.assert_array_equal(dataset.Y[:, -1], dataset.Y[:, -2])  # rows after the blow-up hold the last finite mesh
    loaded = load_dataset(save_dataset(dataset, tmp_path / "unstable.npz"))
    assert loaded.unstable.all() and loaded.config["collection"]["amplitude_m"] == 20.0


# --- frame plots -------------------------------------------------------------------------------


def _synthetic_swing(n_frames: int = 21) -> np.ndarray:
    """[n_frames, 64, 3]: the rest mesh rotated rigidly about its top edge by a sinusoidal angle."""
    angle = 0.5 * np.sin(2 * np.pi * 0.5 * np.arange(n_frames) * 0.05)[:, None]
    rest = rest_mesh().reshape(-1, 3)
    depth = 1.5 - rest[:, 2]  # distance below the held edge
    frames = np.repeat(rest[None], n_frames, axis=0)
    frames[..., 1] = depth * np.sin(angle)
    frames[..., 2] = 1.5 - depth * np.cos(angle)
    return frames


def test_plot_mesh_frames_writes_a_png_with_the_held_edge(tmp_path):
    import matplotlib.image

    Y = _synthetic_swing()
    path = plot_mesh_frames(Y.reshape(len(Y), -1), [0, 10, 20], tmp_path / "frames.png", title="swing")
    image = matplotlib.image.imread(path)
    two_rows = matplotlib.image.imread(plot_mesh_frames(Y, [0, 10, 20], tmp_path / "pred.png", predicted=Y + 0.05))
    assert image.shape[1] > image.shape[0] and two_rows.shape[0] > 1.5 * image.shape[0]
    red = (image[..., 0] > 0.7) & (image[..., 1] < 0.3) & (image[..., 2] < 0.3)
    assert red.sum() > 100  # the held edge is highlighted in red


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"times": [0, 21]}, r"times must lie in \[0, 20\]"),
        ({"times": []}, "times must be a non-empty sequence"),
        ({"Y": np.zeros((5, 190))}, "Y must be"),
        ({"predicted": np.zeros((3, 64, 3))}, "predicted must have the shape of Y"),
        ({"path": "frames.jpg"}, r"path must end with \.png"),
    ],
)
def test_plot_mesh_frames_rejects_bad_input(tmp_path, kwargs, message):
    arguments = {"Y": _synthetic_swing(), "times": [0, 5], "path": tmp_path / "f.png", **kwargs}
    with pytest.raises(ValueError, match=message):
        plot_mesh_frames(**arguments)
