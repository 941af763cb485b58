"""Import and export of the authors' CSV data layout.

One folder per oscillation range R, named ``8x8_rng_swing_{R}_deg/`` (``{n}x{n}`` for other
mesh sizes), holding for every trajectory i = 0 … P-1 (the authors released P = 51):

* ``state_samples_rng_swing_{i}.csv``: N rows × 3·n² comma-separated coordinates, m,
  node-major (x, y, z of node 0, then node 1, …);
* ``input_samples_rng_swing_{i}.csv``: N rows × 3 comma-separated end-effector deltas
  (ΔX, ΔY, ΔZ), m per control step; row t drives state t → t+1, the last row is unused.

Reading is tolerant of what other tools write and strict about content: blank lines and
whitespace around values are ignored, a UTF-8 byte-order mark is ignored, and a first row
whose fields are *all* non-numeric is taken as a header and skipped (the authors' files
have none). Everything else that is not a finite number in the expected number of
columns raises ValueError naming the file, the line and the column; so do a missing
partner file, gaps in the indices, and state/input files with different row counts.
Values are written with ``repr`` (shortest exact form), so export → import is lossless.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from cloth_gym.utils import atomic_open
from cloth_gym.data.dataset import ClothDataset, format_range

STATE_PREFIX = "state_samples_rng_swing_"
INPUT_PREFIX = "input_samples_rng_swing_"
_FOLDER_PATTERN = re.compile(r"^(\d+)x(\d+)_rng_swing_(\d+(?:\.\d+)?)_deg$")
_SAMPLE_PATTERN = re.compile(rf"^({STATE_PREFIX}|{INPUT_PREFIX})(\d+)\.csv$")
_CSV_CONTROL_DIM = 3


def csv_folder_name(range_deg: float, n_side: int = 8) -> str:
    """Folder name of range R: ``8x8_rng_swing_30_deg``."""
    return f"{n_side}x{n_side}_rng_swing_{format_range(range_deg)}_deg"


def parse_csv_folder_name(name: str) -> tuple[int, float]:
    """(n_side, R in degrees) from a folder name like ``8x8_rng_swing_30_deg``; ValueError otherwise."""
    match = _FOLDER_PATTERN.match(name)
    if not match or match.group(1) != match.group(2):
        raise ValueError(
            f"folder name {name!r} does not follow the authors' layout '{{n}}x{{n}}_rng_swing_{{R}}_deg' "
            "(e.g. '8x8_rng_swing_30_deg')"
        )
    return int(match.group(1)), float(match.group(3))


def export_csv(dataset: ClothDataset, root_dir: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write ``dataset`` in the authors' layout under ``root_dir``; returns the range folder.

    E = 2 controls are written as (ΔX = 0, ΔY, ΔZ). Every file is written atomically. If the
    folder already holds sample files, FileExistsError is raised unless ``overwrite``; then
    files with indices ≥ P left from an earlier, larger export are removed, so the folder
    always holds exactly this dataset. The oscillation parameters are not part of the
    layout (keep the ``.npz`` for them).
    """
    folder = Path(root_dir) / csv_folder_name(dataset.range_deg, dataset.n_side)
    existing = _sample_files(folder) if folder.is_dir() else []
    if existing and not overwrite:
        raise FileExistsError(f"{folder} already holds {len(existing)} sample files; pass overwrite=True to replace them")
    U = dataset.U
    if dataset.control_dim == 2:
        U = np.concatenate([np.zeros(U.shape[:2] + (1,)), U], axis=2)
    for index in range(dataset.n_trajectories):
        _write_matrix(folder / f"{STATE_PREFIX}{index}.csv", dataset.Y[index])
        _write_matrix(folder / f"{INPUT_PREFIX}{index}.csv", U[index])
    for path in existing:
        if _sample_index(path) >= dataset.n_trajectories:
            path.unlink()
    return folder


def load_csv(folder: str | os.PathLike) -> ClothDataset:
    """Read one range folder in the authors' layout.

    Returns a :class:`ClothDataset` with Y [P, N, 3·n²], U [P, N, 3] = (ΔX, ΔY, ΔZ) as
    stored (use :meth:`ClothDataset.with_yz_controls` for E = 2), R and n from the folder
    name, unknown oscillation parameters as NaN, ``unstable`` all False and ``seed`` None.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"no CSV range folder at {str(folder)!r}")
    n_side, range_deg = parse_csv_folder_name(folder.name)
    pairs = _paired_sample_files(folder)
    states, inputs = [], []
    for state_path, input_path in pairs:
        states.append(_read_matrix(state_path, 3 * n_side * n_side, f"{n_side * n_side} nodes × x,y,z"))
        inputs.append(_read_matrix(input_path, _CSV_CONTROL_DIM, "ΔX,ΔY,ΔZ"))
        if len(states[-1]) != len(inputs[-1]):
            raise ValueError(
                f"{state_path} has {len(states[-1])} rows but its partner {input_path.name} has "
                f"{len(inputs[-1])}; both must have one row per time step"
            )
        if len(states[-1]) != len(states[0]):
            raise ValueError(
                f"{state_path} has {len(states[-1])} rows but {pairs[0][0].name} has {len(states[0])}; "
                "all trajectories of a range must have the same length"
            )
    n_traj = len(pairs)
    unknown = np.full(n_traj, np.nan)
    return ClothDataset(
        Y=np.stack(states), U=np.stack(inputs), gamma=unknown, f_y=unknown.copy(), f_z=unknown.copy(),
        unstable=np.zeros(n_traj, dtype=bool), range_deg=range_deg, seed=None,
        config={"source": "csv", "folder": folder.name},
    )


def load_csv_ranges(root_dir: str | os.PathLike) -> dict[float, ClothDataset]:
    """Read every ``{n}x{n}_rng_swing_{R}_deg`` folder directly under ``root_dir``, keyed by R (sorted)."""
    root = Path(root_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"no folder at {str(root)!r}")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and _FOLDER_PATTERN.match(p.name))
    if not folders:
        raise ValueError(f"{root} holds no folder named like '8x8_rng_swing_{{R}}_deg'")
    datasets = [load_csv(folder) for folder in folders]
    return {ds.range_deg: ds for ds in sorted(datasets, key=lambda ds: ds.range_deg)}


def _sample_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and _SAMPLE_PATTERN.match(p.name))


def _sample_index(path: Path) -> int:
    return int(_SAMPLE_PATTERN.match(path.name).group(2))


def _paired_sample_files(folder: Path) -> list[tuple[Path, Path]]:
    """[(state file, input file)] for indices 0 … P-1; ValueError on gaps, orphans or duplicates."""
    by_kind: dict[str, dict[int, Path]] = {STATE_PREFIX: {}, INPUT_PREFIX: {}}
    for path in _sample_files(folder):
        kind, index = _SAMPLE_PATTERN.match(path.name).groups()
        if int(index) in by_kind[kind]:
            raise ValueError(f"{folder}: {path.name} and {by_kind[kind][int(index)].name} have the same index")
        by_kind[kind][int(index)] = path
    states, inputs = by_kind[STATE_PREFIX], by_kind[INPUT_PREFIX]
    if not states and not inputs:
        raise ValueError(f"{folder} holds no {STATE_PREFIX}{{i}}.csv / {INPUT_PREFIX}{{i}}.csv files")
    for have, lack, prefix in ((states, inputs, INPUT_PREFIX), (inputs, states, STATE_PREFIX)):
        orphans = sorted(set(have) - set(lack))
        if orphans:
            names = ", ".join(f"{prefix}{i}.csv" for i in orphans[:5])
            raise ValueError(f"{folder}: missing partner file(s) {names}{' …' if len(orphans) > 5 else ''}")
    gaps = sorted(set(range(max(states) + 1)) - set(states))
    if gaps:
        raise ValueError(f"{folder}: sample indices must run 0 … {max(states)} without gaps; missing {gaps}")
    return [(states[i], inputs[i]) for i in range(len(states))]


def _read_matrix(path: Path, n_columns: int, column_meaning: str) -> np.ndarray:
    """[rows, n_columns] float64 from a comma-separated file (rules in the module docstring)."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as error:
        raise ValueError(f"{path}: not a UTF-8 text file ({error})") from error
    lines = [(number, line) for number, line in enumerate(text.splitlines(), start=1) if line.strip()]
    if lines and _is_header(lines[0][1]):
        lines = lines[1:]
    if not lines:
        raise ValueError(f"{path}: no data rows")
    rows = np.empty((len(lines), n_columns))
    for row, (number, line) in enumerate(lines):
        fields = line.split(",")
        if len(fields) != n_columns:
            raise ValueError(
                f"{path}, line {number}: {len(fields)} columns, expected {n_columns} ({column_meaning})"
            )
        rows[row] = _parse_fields(fields, path, number)
    return rows


def _parse_fields(fields: list[str], path: Path, line_number: int) -> np.ndarray:
    try:
        values = np.array(fields, dtype=np.float64)
        bad_columns = np.flatnonzero(~np.isfinite(values))
    except ValueError:
        bad_columns = [i for i, text in enumerate(fields) if not _is_number(text)]
    if len(bad_columns):
        column = int(bad_columns[0])
        raise ValueError(
            f"{path}, line {line_number}, column {column + 1}: {fields[column].strip()!r} is not a finite number"
        )
    return values


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _is_header(line: str) -> bool:
    """A row of names: every field non-empty and non-numeric."""
    return all(field.strip() and not _is_number(field) for field in line.split(","))


def _write_matrix(path: Path, matrix: np.ndarray) -> None:
    with atomic_open(path, "w") as handle:
        for row in np.asarray(matrix, dtype=np.float64).tolist():
            handle.write(",".join(map(repr, row)) + "\n")
