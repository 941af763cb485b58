"""Fault injection for every file cloth_gym writes: a write that fails half-way (an exception
or KeyboardInterrupt in the writer, a failing ``os.replace``) leaves the previous content in
place, or leaves a state that the loaders detect and refuse; it never leaves temporary files.

Files covered: dataset ``.npz`` (save_dataset), the CSV export folder (export_csv), the sim's
OBJ mesh (cloth_gym.sim.mesh.write_obj), PNG frame strips (plot_mesh_frames), and the shared
helper underneath all single files (cloth_gym.utils.atomic_open).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

import cloth_gym.data.csv_io as csv_io
import cloth_gym.utils as utils
from cloth_gym.data import ClothDataset, export_csv, load_csv, load_dataset, save_dataset
from cloth_gym.plotting import plot_mesh_frames
from cloth_gym.sim.mesh import grid_positions, grid_triangles, write_obj

FAULTS = [RuntimeError("disk full"), KeyboardInterrupt()]
FAULT_IDS = ["error", "interrupt"]


def dataset(seed: int, n_traj: int = 3) -> ClothDataset:
    rng = np.random.default_rng(seed)
    return ClothDataset(
        Y=rng.standard_normal((n_traj, 5, 192)), U=rng.uniform(-0.1, 0.1, (n_traj, 5, 2)),
        gamma=rng.uniform(-1, 1, n_traj), f_y=rng.uniform(0.3, 0.6, n_traj), f_z=rng.uniform(0.3, 0.6, n_traj),
        unstable=np.zeros(n_traj, dtype=bool), range_deg=30.0, seed=seed, config={"seed": seed},
    )


def snapshot(root: Path) -> dict[str, bytes]:
    """{relative path: content} of every file under ``root`` (hidden ones included)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


class FailOnCall:
    """Wraps ``function``: the ``n``-th call (1-based) does ``before`` (e.g. a partial write) and raises ``fault``."""

    def __init__(self, function, n: int, fault: BaseException, before=None) -> None:
        self.function, self.n, self.fault, self.before, self.calls = function, n, fault, before, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.calls == self.n:
            if self.before is not None:
                self.before(*args, **kwargs)
            raise self.fault
        return self.function(*args, **kwargs)


# ----------------------------------------------------------------------------- atomic_open (all single files)
@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_IDS)
def test_atomic_open_keeps_the_old_file_when_the_writer_fails_half_way(tmp_path, fault):
    target = tmp_path / "f.txt"
    target.write_text("old")
    with pytest.raises(type(fault)):
        with utils.atomic_open(target, "w") as handle:
            handle.write("new, half")
            handle.flush()
            raise fault
    assert snapshot(tmp_path) == {"f.txt": b"old"}


@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_IDS)
def test_atomic_open_keeps_the_old_file_when_the_rename_fails(tmp_path, monkeypatch, fault):
    target = tmp_path / "f.bin"
    target.write_bytes(b"old")
    monkeypatch.setattr(utils.os, "replace", FailOnCall(os.replace, 1, fault))
    with pytest.raises(type(fault)):
        with utils.atomic_open(target) as handle:
            handle.write(b"new")
    assert snapshot(tmp_path) == {"f.bin": b"old"}


def test_atomic_write_csv_writes_the_rows_and_keeps_the_old_file_on_bad_rows(tmp_path):
    target = tmp_path / "t.csv"
    assert utils.atomic_write_csv(target, [{"a": 1, "b": 0.5}, {"a": 2, "b": 1.5}]) == target
    assert target.read_bytes() == b"a,b\r\n1,0.5\r\n2,1.5\r\n"  # csv's own line ends, as before
    with pytest.raises(ValueError, match="not in fieldnames"):
        utils.atomic_write_csv(target, [{"a": 1}, {"c": 3}])
    assert snapshot(tmp_path) == {"t.csv": b"a,b\r\n1,0.5\r\n2,1.5\r\n"}


# ----------------------------------------------------------------------------- .npz datasets
@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_IDS)
def test_save_dataset_fault_in_the_writer_keeps_the_previous_file(tmp_path, monkeypatch, fault):
    path = save_dataset(dataset(0), tmp_path / "d.npz")
    before = snapshot(tmp_path)

    def partial(handle, **arrays):
        handle.write(b"PK\x03\x04 half an archive")

    monkeypatch.setattr(np, "savez_compressed", FailOnCall(np.savez_compressed, 1, fault, before=partial))
    with pytest.raises(type(fault)):
        save_dataset(dataset(1), path)
    assert snapshot(tmp_path) == before
    np.testing.assert_array_equal(load_dataset(path).Y, dataset(0).Y)


@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_IDS)
def test_save_dataset_fault_in_the_rename_keeps_the_previous_file(tmp_path, monkeypatch, fault):
    path = save_dataset(dataset(0), tmp_path / "d.npz")
    before = snapshot(tmp_path)
    monkeypatch.setattr(utils.os, "replace", FailOnCall(os.replace, 1, fault))
    with pytest.raises(type(fault)):
        save_dataset(dataset(1), path)
    assert snapshot(tmp_path) == before


def test_a_truncated_npz_is_detected(tmp_path):
    """What a non-atomic writer killed half-way would leave: refused, not half-loaded."""
    path = save_dataset(dataset(0), tmp_path / "d.npz")
    data = path.read_bytes()
    for cut in (10, len(data) // 3, len(data) - 30):
        path.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=r"d\.npz"):
            load_dataset(path)


# ----------------------------------------------------------------------------- CSV export folders
@pytest.fixture
def exported(tmp_path):
    folder = export_csv(dataset(0), tmp_path)
    (folder / "notes.txt").write_text("user notes")
    return tmp_path, folder


@pytest.mark.parametrize("n", [1, 4, 6], ids=["first-file", "mid-way", "last-file"])
@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_IDS)
def test_export_csv_fault_while_writing_files_keeps_the_previous_export(exported, monkeypatch, fault, n):
    root, folder = exported
    before = snapshot(root)

    def partial(path, matrix):
        path.write_text("0.1,0.2\n")  # a torn file in the staging folder

    monkeypatch.setattr(csv_io, "_write_matrix", FailOnCall(csv_io._write_matrix, n, fault, before=partial))
    with pytest.raises(type(fault)):
        export_csv(dataset(1, n_traj=4), root, overwrite=True)
    assert snapshot(root) == before  # old folder byte-identical, staging folder gone
    np.testing.assert_array_equal(load_csv(folder).Y, dataset(0).Y)


@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_IDS)
def test_export_csv_fault_while_carrying_files_over_keeps_the_previous_export(exported, monkeypatch, fault):
    root, _ = exported
    before = snapshot(root)
    monkeypatch.setattr(csv_io.shutil, "copy2", FailOnCall(csv_io.shutil.copy2, 1, fault))
    with pytest.raises(type(fault)):
        export_csv(dataset(1), root, overwrite=True)
    assert snapshot(root) == before


@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_IDS)
def test_export_csv_fault_in_the_swap_rolls_back(exported, monkeypatch, fault):
    root, folder = exported
    before = snapshot(root)
    # Call 1 moves the old folder aside, call 2 (staging -> folder) fails, call 3 rolls back.
    monkeypatch.setattr(csv_io.os, "replace", FailOnCall(os.replace, 2, fault))
    with pytest.raises(type(fault)):
        export_csv(dataset(1), root, overwrite=True)
    assert snapshot(root) == before
    np.testing.assert_array_equal(load_csv(folder).Y, dataset(0).Y)


def test_export_csv_killed_inside_the_swap_is_detected(exported, monkeypatch):
    """Neither the swap nor its roll-back completes (as if the process were killed between
    the renames): the range folder is absent and load_csv names the leftover backup."""
    root, folder = exported

    real_replace, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) >= 2:
            raise SystemExit("killed")
        real_replace(src, dst)

    monkeypatch.setattr(csv_io.os, "replace", replace)
    with pytest.raises(SystemExit):
        export_csv(dataset(1), root, overwrite=True)
    monkeypatch.undo()
    assert not folder.exists()
    with pytest.raises(FileNotFoundError, match=r"interrupted export left its previous content in \['\.8x8_rng_swing_30_deg\..*\.old'\]"):
        load_csv(folder)
    leftover = next(root.glob(".8x8_rng_swing_30_deg.*.old"))
    np.testing.assert_array_equal(load_csv(leftover.rename(folder)).Y, dataset(0).Y)  # nothing was lost


def test_a_folder_mixed_by_a_file_by_file_writer_is_refused(exported):
    """What the earlier file-by-file export left when it failed half-way: refused."""
    root, folder = exported
    newer = export_csv(dataset(1), root / "newer")
    for name in ("state_samples_rng_swing_0.csv", "input_samples_rng_swing_0.csv"):
        (folder / name).write_bytes((newer / name).read_bytes())
    with pytest.raises(ValueError, match="incomplete or mixed export"):
        load_csv(folder)


def test_export_csv_into_a_fresh_folder_that_fails_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(csv_io, "_write_matrix", FailOnCall(csv_io._write_matrix, 3, KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        export_csv(dataset(1), tmp_path)
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- OBJ meshes
@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_IDS)
def test_write_obj_fault_keeps_the_previous_mesh(tmp_path, monkeypatch, fault):
    path = tmp_path / "cloth.obj"
    write_obj(str(path), grid_positions(3, 1.0), grid_triangles(3))
    before = snapshot(tmp_path)
    monkeypatch.setattr(utils.os, "replace", FailOnCall(os.replace, 1, fault))
    with pytest.raises(type(fault)):
        write_obj(str(path), grid_positions(4, 2.0), grid_triangles(4))
    assert snapshot(tmp_path) == before
    assert before["cloth.obj"].count(b"\nv ") + 1 == 9  # still the 3×3 grid


# ----------------------------------------------------------------------------- PNG plots
@pytest.mark.parametrize("fault", FAULTS, ids=FAULT_IDS)
def test_plot_fault_half_way_through_savefig_keeps_the_previous_png(tmp_path, monkeypatch, fault):
    frames = np.random.default_rng(0).standard_normal((4, 192))
    path = plot_mesh_frames(frames, [0, 3], tmp_path / "frames.png")
    before = snapshot(tmp_path)

    def partial(self, handle, **kwargs):
        handle.write(b"\x89PNG\r\n\x1a\n half an image")

    failing = FailOnCall(Figure.savefig, 1, fault, before=partial)
    monkeypatch.setattr(Figure, "savefig", lambda self, *args, **kwargs: failing(self, *args, **kwargs))
    with pytest.raises(type(fault)):
        plot_mesh_frames(frames + 1.0, [0, 1, 2], path)
    assert snapshot(tmp_path) == before
