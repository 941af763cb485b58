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

Exports are all-or-nothing: :func:`export_csv` writes every file into a hidden temporary
sibling folder ``.{name}.*.partial`` and swaps it in with directory renames, so the range
folder holds either the complete old export or the complete new one, never a mix. It also
writes ``manifest.json`` (the sample files, their sizes and SHA-256 checksums); when a folder
has one, :func:`load_csv` refuses (ValueError) a folder whose sample files differ from it —
missing, extra, or changed files, i.e. an incomplete or mixed folder. Folders without a
manifest (the authors' release, hand-made data) are read as they are. A process killed
during the swap (between its two renames) leaves the range folder absent and its
previous content in ``.{name}.*.old``; :func:`load_csv` then names that leftover.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from cloth_gym.data.dataset import ClothDataset, format_range
from cloth_gym.utils import check_int, check_path

STATE_PREFIX = "state_samples_rng_swing_"
INPUT_PREFIX = "input_samples_rng_swing_"
_FOLDER_PATTERN = re.compile(r"^(\d+)x(\d+)_rng_swing_(\d+(?:\.\d+)?)_deg$")
_SAMPLE_PATTERN = re.compile(rf"^({STATE_PREFIX}|{INPUT_PREFIX})(\d+)\.csv$")
_CSV_CONTROL_DIM = 3
MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "cloth_gym CSV export"
MANIFEST_VERSION = 1


def csv_folder_name(range_deg: float, n_side: int = 8) -> str:
    """Folder name of range R: ``8x8_rng_swing_30_deg``."""
    n_side = check_int(n_side, "n_side", minimum=2)
    return f"{n_side}x{n_side}_rng_swing_{format_range(range_deg)}_deg"


def parse_csv_folder_name(name: str) -> tuple[int, float]:
    """(n_side, R in degrees) from a folder name like ``8x8_rng_swing_30_deg``; ValueError otherwise."""
    if not isinstance(name, str):
        raise TypeError(f"name must be a folder name (str), got {type(name).__name__}")
    match = _FOLDER_PATTERN.match(name)
    if not match or match.group(1) != match.group(2) or int(match.group(1)) < 2:
        raise ValueError(
            f"folder name {name!r} does not follow the authors' layout '{{n}}x{{n}}_rng_swing_{{R}}_deg' "
            "(e.g. '8x8_rng_swing_30_deg')"
        )
    return int(match.group(1)), float(match.group(3))


def export_csv(dataset: ClothDataset, root_dir: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write ``dataset`` in the authors' layout under ``root_dir``, all or nothing; returns the range folder.

    E = 2 controls are written as (ΔX = 0, ΔY, ΔZ). The files and ``manifest.json`` are
    written into a hidden temporary sibling folder that then replaces the range folder (see
    the module docstring): on any failure, including KeyboardInterrupt, the previous folder
    is left exactly as it was. If the folder already holds sample files, FileExistsError is
    raised unless ``overwrite``; then its sample files are all replaced (none of an earlier,
    larger export survive) and other files in it are carried over. The oscillation
    parameters are not part of the layout (keep the ``.npz`` for them).
    """
    if not isinstance(dataset, ClothDataset):
        raise TypeError(f"dataset must be a ClothDataset, got {type(dataset).__name__}")
    root = check_path(root_dir, "root_dir")
    if not isinstance(overwrite, bool):
        raise TypeError(f"overwrite must be a bool, got {type(overwrite).__name__}")
    folder = root / csv_folder_name(dataset.range_deg, dataset.n_side)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{folder} exists and is not a folder")
    existing = _sample_files(folder) if folder.is_dir() else []
    if existing and not overwrite:
        raise FileExistsError(f"{folder} already holds {len(existing)} sample files; pass overwrite=True to replace them")
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=root, prefix=f".{folder.name}.", suffix=".partial"))
    try:
        os.chmod(staging, 0o777 & ~_current_umask())  # mkdtemp creates 0700 folders
        _write_export(dataset, staging)
        if folder.is_dir():
            _carry_over_other_files(folder, staging)
        _swap_in(staging, folder)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return folder


def _write_export(dataset: ClothDataset, staging: Path) -> None:
    """Every sample file, then the manifest (sizes and SHA-256 of the sample files), into ``staging``."""
    U = dataset.U
    if dataset.control_dim == 2:
        U = np.concatenate([np.zeros(U.shape[:2] + (1,)), U], axis=2)
    files = {}
    for index in range(dataset.n_trajectories):
        for prefix, matrix in ((STATE_PREFIX, dataset.Y[index]), (INPUT_PREFIX, U[index])):
            name = f"{prefix}{index}.csv"
            files[name] = _write_matrix(staging / name, matrix)
    manifest = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION,
                "n_trajectories": dataset.n_trajectories, "files": files}
    with open(staging / MANIFEST_NAME, "w", encoding="utf-8") as handle:
        handle.write(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        handle.flush()
        os.fsync(handle.fileno())


def _carry_over_other_files(folder: Path, staging: Path) -> None:
    """Copy what is not a sample file or the manifest (notes, plots, …) from the old folder."""
    for entry in folder.iterdir():
        if entry.name == MANIFEST_NAME or _SAMPLE_PATTERN.match(entry.name):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.copytree(entry, staging / entry.name, symlinks=True)
        else:
            shutil.copy2(entry, staging / entry.name, follow_symlinks=False)


def _swap_in(staging: Path, folder: Path) -> None:
    """Make ``staging`` the range ``folder``; the old folder is kept until the new one is in place."""
    if not folder.exists():
        os.replace(staging, folder)
        return
    backup = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.", suffix=".old"))
    backup.rmdir()  # only the unique name is needed: rename the folder there
    os.replace(folder, backup)
    try:
        os.replace(staging, folder)
    except BaseException:
        os.replace(backup, folder)  # roll back: the previous export is back in place
        raise
    shutil.rmtree(backup, ignore_errors=True)


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def load_csv(folder: str | os.PathLike) -> ClothDataset:
    """Read one range folder in the authors' layout.

    Returns a :class:`ClothDataset` with Y [P, N, 3·n²], U [P, N, 3] = (ΔX, ΔY, ΔZ) as
    stored (use :meth:`ClothDataset.with_yz_controls` for E = 2), R and n from the folder
    name, unknown oscillation parameters as NaN, ``unstable`` all False and ``seed`` None;
    ``config["input_files"]`` lists each trajectory's input file (named in later errors, e.g.
    a ΔX beyond :func:`cloth_gym.data.select_yz`'s round-off tolerance).
    """
    folder = check_path(folder, "folder")
    if not folder.is_dir():
        leftovers = sorted(p.name for p in folder.parent.glob(f".{folder.name}.*.old")) if folder.parent.is_dir() else []
        hint = f" (an interrupted export left its previous content in {leftovers})" if leftovers else ""
        raise FileNotFoundError(f"no CSV range folder at {str(folder)!r}{hint}")
    n_side, range_deg = parse_csv_folder_name(folder.name)
    pairs = _paired_sample_files(folder)
    checksums = _manifest_checksums(folder, [path for pair in pairs for path in pair])
    states, inputs = [], []
    for state_path, input_path in pairs:
        states.append(_read_matrix(state_path, 3 * n_side * n_side, f"{n_side * n_side} nodes × x,y,z", checksums))
        inputs.append(_read_matrix(input_path, _CSV_CONTROL_DIM, "ΔX,ΔY,ΔZ", checksums))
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
        config={"source": "csv", "folder": folder.name, "input_files": [str(path) for _, path in pairs]},
    )


def load_csv_ranges(root_dir: str | os.PathLike) -> dict[float, ClothDataset]:
    """Read every ``{n}x{n}_rng_swing_{R}_deg`` folder directly under ``root_dir``, keyed by R (sorted)."""
    root = check_path(root_dir, "root_dir")
    if not root.is_dir():
        raise FileNotFoundError(f"no folder at {str(root)!r}")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and _FOLDER_PATTERN.match(p.name))
    if not folders:
        raise ValueError(f"{root} holds no folder named like '8x8_rng_swing_{{R}}_deg'")
    datasets = [load_csv(folder) for folder in folders]
    by_range = {ds.range_deg: ds for ds in sorted(datasets, key=lambda ds: ds.range_deg)}
    if len(by_range) != len(datasets):
        raise ValueError(f"{root} holds several folders for the same range (e.g. '30' and '30.0')")
    return by_range


def _sample_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and _SAMPLE_PATTERN.match(p.name))


def _sample_match(path: Path) -> re.Match[str]:
    """The sample-name match of a file :func:`_sample_files` kept (so it matches)."""
    match = _SAMPLE_PATTERN.match(path.name)
    assert match is not None, path.name
    return match


def _sample_index(path: Path) -> int:
    return int(_sample_match(path).group(2))


def _paired_sample_files(folder: Path) -> list[tuple[Path, Path]]:
    """[(state file, input file)] for indices 0 … P-1; ValueError on gaps, orphans or duplicates."""
    by_kind: dict[str, dict[int, Path]] = {STATE_PREFIX: {}, INPUT_PREFIX: {}}
    for path in _sample_files(folder):
        kind, index = _sample_match(path).groups()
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


_INCOMPLETE = (
    "the folder is an incomplete or mixed export; export it again, or delete "
    f"{MANIFEST_NAME} to load the files as they are"
)


def _manifest_checksums(folder: Path, sample_paths: list[Path]) -> dict[str, tuple[int, str]] | None:
    """{file name: (bytes, sha256)} from the folder's manifest (None without one).

    ValueError if the manifest is unreadable or its file list differs from ``sample_paths``.
    """
    manifest_path = folder / MANIFEST_NAME
    if not manifest_path.is_file():
        return None
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as error:  # JSONDecodeError is a ValueError
        raise ValueError(f"{manifest_path}: not a valid export manifest (not UTF-8 JSON: {error}); {_INCOMPLETE}") from None
    checksums = _manifest_entries(manifest)
    if checksums is None:
        raise ValueError(
            f"{manifest_path}: not a valid export manifest (expected a JSON object with \"files\": "
            f"{{name: {{\"bytes\": int, \"sha256\": str}}}}); {_INCOMPLETE}"
        )
    if manifest.get("format") != MANIFEST_FORMAT or manifest.get("version") != MANIFEST_VERSION:
        raise ValueError(f"{manifest_path}: not a {MANIFEST_FORMAT} manifest version {MANIFEST_VERSION}; {_INCOMPLETE}")
    present = {path.name for path in sample_paths}
    missing, extra = sorted(set(checksums) - present), sorted(present - set(checksums))
    if missing or extra:
        raise ValueError(
            f"{folder}: sample files differ from {MANIFEST_NAME} (missing {missing[:5]}, not listed {extra[:5]}); "
            f"{_INCOMPLETE}"
        )
    return checksums


def _manifest_entries(manifest: object) -> dict[str, tuple[int, str]] | None:
    """{name: (bytes, sha256)} if ``manifest`` has the documented structure, else None."""
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict):
        return None
    entries = {}
    for name, entry in files.items():
        size = entry.get("bytes") if isinstance(entry, dict) else None
        digest = entry.get("sha256") if isinstance(entry, dict) else None
        if isinstance(size, bool) or not isinstance(size, int) or not isinstance(digest, str):
            return None
        entries[name] = (size, digest)
    return entries


def _read_matrix(
    path: Path, n_columns: int, column_meaning: str, checksums: dict[str, tuple[int, str]] | None = None
) -> np.ndarray:
    """[rows, n_columns] float64 from a comma-separated file (rules in the module docstring).

    With ``checksums`` (from the manifest) the file must have the recorded size and SHA-256.
    """
    data = path.read_bytes()
    if checksums is not None and checksums[path.name] != (len(data), hashlib.sha256(data).hexdigest()):
        raise ValueError(f"{path}: size or SHA-256 differs from {MANIFEST_NAME} (changed after the export); {_INCOMPLETE}")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise ValueError(f"{path}: not a UTF-8 text file ({error})") from None
    lines = [(number, line) for number, line in enumerate(text.splitlines(), start=1) if line.strip()]
    if lines and _is_header(lines[0][1]):
        lines = lines[1:]
    if not lines:
        raise ValueError(f"{path}: no data rows")
    rows = []
    for number, line in lines:
        fields = line.split(",")
        if len(fields) != n_columns:
            raise ValueError(
                f"{path}, line {number}: {len(fields)} columns, expected {n_columns} ({column_meaning})"
            )
        rows.append(_parse_fields(fields, path, number))
    return np.stack(rows)


def _parse_fields(fields: list[str], path: Path, line_number: int) -> np.ndarray:
    try:
        values = np.array(fields, dtype=np.float64)
        bad_columns = np.flatnonzero(~np.isfinite(values))
    except (ValueError, OverflowError):
        values = np.array([float(text) if _is_number(text) else np.nan for text in fields])
        bad_columns = np.flatnonzero(~np.isfinite(values))
    if len(bad_columns):
        column = int(bad_columns[0])
        raise ValueError(
            f"{path}, line {line_number}, column {column + 1}: {fields[column].strip()!r} is not a finite number"
        )
    return values


def _is_number(text: str) -> bool:
    try:
        float(text)
    except (ValueError, OverflowError):
        return False
    return True


def _is_header(line: str) -> bool:
    """A row of names: every field non-empty and non-numeric."""
    return all(field.strip() and not _is_number(field) for field in line.split(","))


def _write_matrix(path: Path, matrix: np.ndarray) -> dict[str, int | str]:
    """Write one sample file (into the staging folder); returns its manifest entry (bytes, sha256)."""
    text = "".join(",".join(map(repr, row)) + "\n" for row in np.asarray(matrix, dtype=np.float64).tolist())
    data = text.encode("utf-8")
    with open(path, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
