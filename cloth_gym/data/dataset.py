"""Cloth trajectory datasets: the in-memory container and its compressed ``.npz`` format.

Trajectory convention
---------------------
A trajectory has N = n_steps + 1 states y_0 … y_{N-1} (y_0 = the rest configuration at
reset) and N control rows u_0 … u_{N-1}: u_t drives y_t → y_{t+1}, so the last row
u_{N-1} is never applied (it is kept so that Y and U have the same number of rows, as in
the authors' CSV release). States are flattened meshes, D = 3·n_side² coordinates in
meters, node-major (x, y, z of node 0, then node 1, …); node k is row k // n_side counted
from the free (bottom) edge, column k % n_side along +X. Controls are per-step
end-effector deltas in meters: E = 2 (ΔY, ΔZ) for data we collect, E = 3 (ΔX, ΔY, ΔZ) as
stored in the authors' CSV files (see :func:`select_yz`).

``.npz`` schema (format version 1), one file per oscillation range R
--------------------------------------------------------------------
=================  ==================  ====================================================
key                shape / dtype       meaning
=================  ==================  ====================================================
format_version     () int64            1
Y                  [P, N, D] float64   meshes, m
U                  [P, N, E] float64   end-effector deltas per control step, m
gamma              [P] float64         inclination γ of u_0, rad (NaN if unknown)
f_y, f_z           [P] float64         oscillation frequencies, Hz (NaN if unknown)
unstable           [P] bool            the simulator went numerically unstable; the rows
                                       after that step repeat the last finite mesh
range_deg          () float64          oscillation range R, degrees
seed               () int64            base seed of the collection (-1 if unknown)
config_json        () str              JSON: cloth config and collection settings
=================  ==================  ====================================================
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from cloth_gym.utils import as_real_array, atomic_open, check_int, check_path, check_real, read_npz

FORMAT_VERSION = 1
_ARRAY_KEYS = ("Y", "U", "gamma", "f_y", "f_z", "unstable")
_SCALAR_KEYS = ("format_version", "range_deg", "seed", "config_json")
_FLOAT_KEYS = ("Y", "U", "gamma", "f_y", "f_z")
_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))  # float32 is widened, float16 refused
NPZ_KEYS = _SCALAR_KEYS + _ARRAY_KEYS


@dataclass(frozen=True, eq=False)
class ClothDataset:
    """P trajectories of one oscillation range (see the module docstring for conventions).

    Attributes:
        Y: [P, N, D] float64 meshes, m (D = 3·n_side²).
        U: [P, N, E] float64 controls, m per control step (E = 2: ΔY, ΔZ; E = 3: ΔX, ΔY, ΔZ).
        gamma, f_y, f_z: [P] float64 oscillation parameters (rad, Hz, Hz); NaN if unknown.
        unstable: [P] bool, True where the simulator went unstable.
        range_deg: oscillation range R, degrees.
        seed: base seed of the collection, or None if unknown (imported data).
        config: JSON-serialisable description (cloth config, collection settings, source).
    """

    Y: np.ndarray
    U: np.ndarray
    gamma: np.ndarray
    f_y: np.ndarray
    f_z: np.ndarray
    unstable: np.ndarray
    range_deg: float
    seed: int | None = None
    config: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        problem = _shape_problem(self.Y, self.U, self.gamma, self.f_y, self.f_z, self.unstable)
        if problem:
            raise ValueError(f"ClothDataset: {problem}")
        check_real(self.range_deg, "ClothDataset: range_deg", "a finite angle >= 0 degrees", minimum=0.0)
        if self.seed is not None:
            check_int(self.seed, "ClothDataset: seed", minimum=0, expected="None or an integer >= 0")
        if not isinstance(self.config, dict):
            raise ValueError(f"ClothDataset: config must be a dict (JSON object), got {type(self.config).__name__}")

    @property
    def n_trajectories(self) -> int:
        """P."""
        return self.Y.shape[0]

    @property
    def n_states(self) -> int:
        """N (= number of control steps + 1)."""
        return self.Y.shape[1]

    @property
    def n_side(self) -> int:
        """Nodes per cloth side (8 for the paper's 8×8 mesh)."""
        return n_side_from_dim(self.Y.shape[2])

    @property
    def control_dim(self) -> int:
        """E."""
        return self.U.shape[2]

    @property
    def params(self) -> np.ndarray:
        """[P, 3] (γ rad, f_Y Hz, f_Z Hz), the layout of ``OscillationParams.as_array``."""
        return np.stack([self.gamma, self.f_y, self.f_z], axis=1)

    def meshes(self) -> np.ndarray:
        """Y as [P, N, n_nodes, 3] (a view)."""
        return self.Y.reshape(self.n_trajectories, self.n_states, -1, 3)

    def subset(self, indices: np.ndarray | list[int] | slice) -> ClothDataset:
        """The trajectories at ``indices`` (integer indices, a boolean mask [P] or a slice)."""
        try:
            pick = np.atleast_1d(np.arange(self.n_trajectories)[indices])
        except (IndexError, TypeError, ValueError):
            raise ValueError(
                f"indices must be integer indices in [-{self.n_trajectories}, {self.n_trajectories}), a boolean "
                f"mask [{self.n_trajectories}] or a slice, got {indices!r}"
            ) from None
        if pick.size == 0:
            raise ValueError(f"indices must select at least one trajectory, got {indices!r}")
        files = self.source_files()
        config = self.config if files is None else {**self.config, "input_files": [files[i] for i in pick]}
        return replace(
            self, Y=self.Y[pick], U=self.U[pick], gamma=self.gamma[pick],
            f_y=self.f_y[pick], f_z=self.f_z[pick], unstable=self.unstable[pick], config=config,
        )

    def stable(self) -> ClothDataset:
        """The trajectories during which the simulator stayed stable."""
        return self.subset(~self.unstable)

    def with_yz_controls(self) -> ClothDataset:
        """This dataset with E = 2 controls (ΔY, ΔZ); see :func:`select_yz` (its errors name the
        trajectory's source file when ``config`` records them, as :func:`cloth_gym.data.load_csv` does)."""
        return replace(self, U=select_yz(self.U, self.source_files()))

    def source_files(self) -> list[str] | None:
        """[P] the file each trajectory's controls were read from (``config["input_files"]`` of an
        imported dataset, kept through :meth:`subset`), or None if not recorded."""
        files = self.config.get("input_files")
        if isinstance(files, list) and len(files) == self.n_trajectories and all(isinstance(f, str) for f in files):
            return list(files)
        return None


# ΔX that real recordings carry as float round-off (the authors' release: up to ~1e-11 m) is zero
# within this tolerance: |ΔX| <= max(DX_ABS_TOL_M, DX_REL_TOL · the trajectory's largest |ΔY|, |ΔZ|).
DX_ABS_TOL_M = 1e-8  # m: 10 nm, far below any real motion (the paper's controls are ~0.1 m per step)
DX_REL_TOL = 1e-6  # relative to the trajectory's control magnitude


def select_yz(U: np.ndarray, files: list[str] | None = None) -> np.ndarray:
    """(ΔY, ΔZ) controls [..., 2] from controls [..., 2] (returned as is) or [..., 3] (ΔX, ΔY, ΔZ), m.

    A ΔX within the documented tolerance counts as zero (float round-off of real exports):
    ``|ΔX| <= max(DX_ABS_TOL_M, DX_REL_TOL · m)`` with ``m`` the largest ``|ΔY|``, ``|ΔZ|`` of
    the same trajectory (the rows along axis −2; for a single row [3], that row). Beyond it —
    or a non-finite ΔX — ValueError naming the trajectory, the step and the value (and, with
    ``files`` [P] for U [P, N, 3], the trajectory's source file): the paper's oscillations lie in
    the Y–Z plane, and dropping a real ΔX would silently change the data. The result for an
    accepted U is ``U[..., 1:]`` exactly.
    """
    U = as_real_array(U, "U", "controls [..., 2] (ΔY, ΔZ) or [..., 3] (ΔX, ΔY, ΔZ) in m", finite=False)
    if U.ndim == 0 or U.shape[-1] not in (2, 3):
        raise ValueError(f"U must have a last axis of 2 (ΔY, ΔZ) or 3 (ΔX, ΔY, ΔZ), got shape {U.shape}")
    if U.shape[-1] == 2 or U.size == 0:
        return U if U.shape[-1] == 2 else U[..., 1:]
    beyond = ~(np.abs(U[..., 0]) <= _dx_tolerance(U))  # NaN compares False: refused too
    if np.any(beyond):
        raise ValueError(_dx_problem(U, beyond, files))
    return U[..., 1:]


def _dx_tolerance(U: np.ndarray) -> np.ndarray:
    """[...] the ΔX tolerance of each row of U [..., 3] (broadcast along its trajectory), m."""
    with np.errstate(invalid="ignore"):
        yz = np.abs(U[..., 1:]).max(axis=-1)
        scale = yz.max(axis=-1, keepdims=True) if U.ndim >= 2 else yz
    return np.maximum(DX_ABS_TOL_M, DX_REL_TOL * scale)


def _dx_problem(U: np.ndarray, beyond: np.ndarray, files: list[str] | None) -> str:
    """The message for the largest offending ΔX: where it is, its value and the tolerance there."""
    dx = np.where(beyond, np.nan_to_num(np.abs(U[..., 0]), nan=np.inf), -1.0)
    where = np.unravel_index(int(np.argmax(dx)), dx.shape)
    value, tolerance = U[..., 0][where], np.broadcast_to(_dx_tolerance(U), dx.shape)[where]
    trajectory = where[:-1] if U.ndim >= 3 else ()
    place = f"trajectory {trajectory[0] if len(trajectory) == 1 else trajectory}, " if trajectory else ""
    place += f"step {where[-1]}" if U.ndim >= 2 else "the row"
    source = f" ({files[trajectory[0]]})" if files is not None and len(trajectory) == 1 and \
        len(files) == U.shape[0] else ""
    return (f"U has a non-zero ΔX beyond the round-off tolerance at {place}{source}: ΔX = {value:.3g} m "
            f"(tolerance {tolerance:.3g} m = max({DX_ABS_TOL_M:g} m, {DX_REL_TOL:g} × the trajectory's "
            f"largest |ΔY|, |ΔZ|)); cannot reduce to (ΔY, ΔZ)")


def n_side_from_dim(dim: int) -> int:
    """n_side such that dim = 3·n_side² (ValueError otherwise)."""
    dim = check_int(dim, "mesh dimension")
    n_side = int(round(np.sqrt(dim / 3)))
    if dim <= 0 or 3 * n_side * n_side != dim:
        raise ValueError(f"mesh dimension must be 3·n_side² (e.g. 192 for 8×8 nodes), got {dim}")
    return n_side


def format_range(range_deg: float) -> str:
    """R as it appears in file names: ``30`` for 30.0, ``22.5`` for 22.5."""
    return f"{check_real(range_deg, 'range_deg', 'a finite angle >= 0 degrees', minimum=0.0):g}"


def npz_filename(range_deg: float, n_side: int = 8) -> str:
    """File name of the ``.npz`` of range R, matching the CSV folder name: ``8x8_rng_swing_30_deg.npz``."""
    n_side = check_int(n_side, "n_side", minimum=2)
    return f"{n_side}x{n_side}_rng_swing_{format_range(range_deg)}_deg.npz"


def save_dataset(dataset: ClothDataset, path: str | os.PathLike) -> Path:
    """Write ``dataset`` as a compressed ``.npz`` (schema in the module docstring), atomically."""
    if not isinstance(dataset, ClothDataset):
        raise TypeError(f"dataset must be a ClothDataset, got {type(dataset).__name__}")
    path = check_path(path, "path")
    if path.suffix != ".npz":
        raise ValueError(f"path must end with .npz, got {str(path)!r}")
    try:
        config_json = json.dumps(dataset.config, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"dataset.config must be JSON-serialisable (finite numbers, str keys): {error}") from None
    arrays = {
        "format_version": np.int64(FORMAT_VERSION),
        "Y": dataset.Y.astype(np.float64, copy=False),
        "U": dataset.U.astype(np.float64, copy=False),
        "gamma": dataset.gamma.astype(np.float64, copy=False),
        "f_y": dataset.f_y.astype(np.float64, copy=False),
        "f_z": dataset.f_z.astype(np.float64, copy=False),
        "unstable": dataset.unstable.astype(bool, copy=False),
        "range_deg": np.float64(dataset.range_deg),
        "seed": np.int64(-1 if dataset.seed is None else dataset.seed),
        "config_json": np.array(config_json),
    }
    with atomic_open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)
    return path


def load_dataset(path: str | os.PathLike) -> ClothDataset:
    """Read a ``.npz`` written by :func:`save_dataset`, validating keys, shapes and values.

    Raises FileNotFoundError if ``path`` does not exist and ValueError naming the file and
    the problem if it is not a readable ``.npz`` of this format (corrupt, foreign keys,
    wrong shapes or dtypes, non-finite meshes or controls, unknown format version).
    """
    path = check_path(path, "path")
    if not path.is_file():
        raise FileNotFoundError(f"no dataset file at {str(path)!r}")
    members = read_npz(path)
    present = sorted(members)
    raw = {key: members[key] for key in NPZ_KEYS if key in members}
    missing = [key for key in NPZ_KEYS if key not in raw]
    if missing:
        raise ValueError(f"{path}: not a cloth dataset, missing keys {missing} (has {present})")
    return _dataset_from_arrays(raw, path)


def _dataset_from_arrays(raw: dict[str, np.ndarray], path: Path) -> ClothDataset:
    """Validate the scalars and dtypes of the archive members (ValueError naming the field), then build."""
    version = raw["format_version"]
    if version.shape != () or version.dtype.kind not in "iu" or int(version) != FORMAT_VERSION:
        shown = version.tolist() if version.size == 1 else f"of shape {version.shape}"
        raise ValueError(f"{path}: format_version {shown} is not supported (expected {FORMAT_VERSION})")
    for key in ("range_deg", "seed", "config_json"):
        if raw[key].shape != ():
            raise ValueError(f"{path}: {key} must be a scalar, got shape {raw[key].shape}")
    range_deg, seed = raw["range_deg"], raw["seed"]
    if range_deg.dtype.kind not in "iuf" or not np.isfinite(range_deg) or range_deg < 0:
        raise ValueError(f"{path}: range_deg must be a finite real scalar >= 0 degrees, got {range_deg!r}")
    if seed.dtype.kind not in "iu" or seed < -1:
        raise ValueError(f"{path}: seed must be an integer scalar >= 0, or -1 if unknown, got {seed!r}")
    if raw["config_json"].dtype.kind != "U":
        raise ValueError(f"{path}: config_json must be a JSON string, got dtype {raw['config_json'].dtype}")
    if raw["unstable"].dtype != np.bool_:
        raise ValueError(f"{path}: unstable must be bool, got {raw['unstable'].dtype}")
    for key in _FLOAT_KEYS:
        if raw[key].dtype not in _FLOAT_DTYPES:
            raise ValueError(f"{path}: {key} must be float64 (or float32), got {raw[key].dtype}")
    try:
        config = json.loads(str(raw["config_json"]))
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: config_json is not valid JSON ({error})") from None
    if not isinstance(config, dict):
        raise ValueError(f"{path}: config_json must hold a JSON object, got a JSON {type(config).__name__}")
    arrays = {key: raw[key].astype(np.float64, copy=False) for key in _FLOAT_KEYS}
    try:
        return ClothDataset(
            **arrays, unstable=raw["unstable"], range_deg=float(range_deg),
            seed=None if int(seed) < 0 else int(seed), config=config,
        )
    except ValueError as error:
        raise ValueError(f"{path}: {str(error).removeprefix('ClothDataset: ')}") from None


def _shape_problem(
    Y: np.ndarray, U: np.ndarray, gamma: np.ndarray, f_y: np.ndarray, f_z: np.ndarray, unstable: np.ndarray
) -> str | None:
    """A description of what is wrong with the arrays of a dataset, or None."""
    if not isinstance(Y, np.ndarray) or Y.ndim != 3:
        return f"Y must be an array [P, N, D], got shape {getattr(Y, 'shape', type(Y).__name__)}"
    P, N, D = Y.shape
    if P < 1 or N < 1:
        return f"Y must hold at least one trajectory with one state, got shape {Y.shape}"
    try:
        n_side_from_dim(D)
    except ValueError as error:
        return f"Y: {error}"
    if not isinstance(U, np.ndarray) or U.ndim != 3 or U.shape[:2] != (P, N) or U.shape[2] not in (2, 3):
        return f"U must be an array [P={P}, N={N}, E in (2, 3)], got shape {getattr(U, 'shape', type(U).__name__)}"
    for name, values in (("gamma", gamma), ("f_y", f_y), ("f_z", f_z), ("unstable", unstable)):
        if not isinstance(values, np.ndarray) or values.shape != (P,):
            return f"{name} must be an array [P={P}], got shape {getattr(values, 'shape', type(values).__name__)}"
    if unstable.dtype != np.bool_:
        return f"unstable must be a bool array, got dtype {unstable.dtype}"
    for name, values in (("Y", Y), ("U", U), ("gamma", gamma), ("f_y", f_y), ("f_z", f_z)):
        if values.dtype not in _FLOAT_DTYPES:
            return f"{name} must be a float64 (or float32) array, got dtype {values.dtype}"
    for name, values in (("Y", Y), ("U", U)):
        if not np.all(np.isfinite(values)):
            return f"{name} contains non-finite values"
    return None


# Means over the 51 trajectories per range R [deg] of the authors' release
# (docs/simulator.md): (travel_y, travel_z, rise) in m, as response_statistics defines them.
AUTHORS_RESPONSE: dict[float, tuple[float, float, float]] = {
    30.0: (1.08, 0.48, 0.39),
    60.0: (1.08, 0.57, 0.42),
    90.0: (1.07, 0.75, 0.46),
    120.0: (0.95, 0.92, 0.44),
}


def response_statistics(Y: np.ndarray) -> dict[str, np.ndarray]:
    """Per-trajectory swing statistics of meshes Y [P, N, D] (as in docs/simulator.md).

    Returns a dict of [P] arrays, meters:
        ``travel_y``, ``travel_z``: peak-to-peak range over time of the mean Y / Z of the
        bottom (free) edge, nodes 0 … n_side-1;
        ``rise``: largest increase over time of (bottom-edge mean Z − top-edge mean Z)
        relative to its value at t = 0 (how far the free edge swings up towards the hands).
    """
    Y = as_real_array(Y, "Y", "meshes [P, N, D] in m", finite=False)
    if Y.ndim != 3 or 0 in Y.shape[:2]:
        raise ValueError(f"Y must be meshes [P, N, D] with P, N >= 1, got shape {Y.shape}")
    n_side = n_side_from_dim(Y.shape[2])
    nodes = Y.reshape(Y.shape[0], Y.shape[1], -1, 3)
    bottom = nodes[:, :, :n_side].mean(axis=2)
    top = nodes[:, :, -n_side:].mean(axis=2)
    gap_z = bottom[..., 2] - top[..., 2]
    return {
        "travel_y": np.ptp(bottom[..., 1], axis=1),
        "travel_z": np.ptp(bottom[..., 2], axis=1),
        "rise": np.max(gap_z - gap_z[:, :1], axis=1),
    }


def check_named_range(dataset: ClothDataset, path: str | os.PathLike) -> ClothDataset:
    """``dataset`` if the file name ``path`` it was read from names its range and mesh size
    (ends with :func:`npz_filename`, e.g. ``mocap_8x8_rng_swing_30_deg.npz``); ValueError naming the
    file otherwise (a file named for R = 60 holding R = 30 data is never used as R = 60)."""
    expected = npz_filename(dataset.range_deg, dataset.n_side)
    if not Path(path).name.endswith(expected):
        raise ValueError(f"{path}: holds R = {format_range(dataset.range_deg)}° data of an {dataset.n_side}×"
                         f"{dataset.n_side} mesh, but its name does not end with {expected!r}")
    return dataset


def load_dataset_dir(directory: str | os.PathLike) -> dict[float, ClothDataset]:
    """Every ``*_rng_swing_*_deg.npz`` directly in ``directory`` (see :func:`npz_filename`), keyed by R (sorted)."""
    directory = check_path(directory, "directory")
    if not directory.is_dir():
        raise FileNotFoundError(f"no dataset folder at {str(directory)!r}")
    datasets = []
    for path in sorted(directory.glob("*_rng_swing_*_deg.npz")):
        datasets.append(check_named_range(load_dataset(path), path))
    if not datasets:
        raise ValueError(f"{directory} holds no dataset files named like '8x8_rng_swing_30_deg.npz'")
    by_range = {ds.range_deg: ds for ds in datasets}
    if len(by_range) != len(datasets):
        raise ValueError(f"{directory} holds several dataset files for the same range")
    return dict(sorted(by_range.items()))


def summary_markdown(datasets: dict[float, ClothDataset], wall_times_s: dict[float, float] | None = None) -> str:
    """Markdown table per range: P, (wall time), unstable count, mean ± std of the swing statistics, m."""
    if not isinstance(datasets, dict) or not all(isinstance(d, ClothDataset) for d in datasets.values()):
        raise TypeError("datasets must be a dict {range_deg: ClothDataset}")
    if wall_times_s and set(wall_times_s) != set(datasets):
        raise ValueError(f"wall_times_s must have the keys of datasets {sorted(datasets)}, got {sorted(wall_times_s)}")
    header = ["R [deg]", "P"] + (["wall time [s]"] if wall_times_s else []) + [
        "unstable", "bottom-edge travel Y [m]", "bottom-edge travel Z [m]", "rise [m]"
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for range_deg, dataset in datasets.items():
        stats = response_statistics(dataset.Y)
        cells = [format_range(range_deg), str(dataset.n_trajectories)]
        if wall_times_s:
            cells.append(f"{wall_times_s[range_deg]:.1f}")
        cells.append(str(int(dataset.unstable.sum())))
        cells += [f"{stats[key].mean():.2f} ± {stats[key].std():.2f}" for key in ("travel_y", "travel_z", "rise")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
