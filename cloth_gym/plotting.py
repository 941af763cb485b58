"""PNG figures of cloth meshes (matplotlib, Agg canvas; pyplot's global state is never touched)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MultipleLocator

from cloth_gym.data.dataset import n_side_from_dim
from cloth_gym.utils import as_real_array, atomic_open, check_int, check_path, check_real

TRUE_COLOR = "tab:blue"
PREDICTED_COLOR = "tab:orange"
HELD_EDGE_COLOR = "tab:red"
GHOST_COLOR = "0.8"
GRID_SPACING = 0.5  # m, between the grid lines of every panel


def plot_mesh_frames(
    Y: np.ndarray,
    times: Sequence[int],
    path: str | os.PathLike,
    predicted: np.ndarray | None = None,
    title: str | None = None,
    dt: float = 0.05,
    labels: tuple[str, str] = ("true", "predicted"),
    view: tuple[float, float] = (18.0, -38.0),
) -> Path:
    """Save a strip of 3D views of the mesh at the control steps ``times`` as a PNG, atomically.

    Args:
        Y: one trajectory of meshes, [T, 3·n²] (node-major x, y, z) or [T, n², 3], m.
        times: control-step indices into Y (0 <= t < T), one column each.
        path: output ``.png`` file.
        predicted: optional second trajectory of the same shape, drawn as a second row
            with the true mesh in light grey behind it (e.g. a model's prediction).
        title: figure title.
        dt: control period, s (for the column labels).
        labels: row labels (true, predicted).
        view: (elevation, azimuth) of the 3D camera, degrees.

    The held (top) edge is drawn in red with the two held corners marked; all panels share
    the same axis limits with equal scale and grid lines every 0.5 m, so motion between
    frames is visible as is.
    """
    path = check_path(path, "path")
    if path.suffix.lower() != ".png":
        raise ValueError(f"path must end with .png, got {str(path)!r}")
    true_nodes = _as_nodes(Y, "Y")
    rows = [true_nodes] if predicted is None else [true_nodes, _as_nodes(predicted, "predicted")]
    if predicted is not None and rows[1].shape != true_nodes.shape:
        raise ValueError(f"predicted must have the shape of Y {true_nodes.shape}, got {rows[1].shape}")
    steps = _validated_times(times, len(true_nodes))
    dt = check_real(dt, "dt", "a finite control period > 0 s", minimum=0.0, strict=True)
    _check_text_args(title, labels, view)
    n_side = n_side_from_dim(3 * true_nodes.shape[1])
    limits = _cube_limits(np.concatenate([nodes[steps] for nodes in rows]))

    figure = Figure(figsize=(1.9 * len(steps), 2.1 * len(rows) + (0.4 if title else 0.0)), dpi=110)
    FigureCanvasAgg(figure)
    for row, nodes in enumerate(rows):
        for column, step in enumerate(steps):
            axes = figure.add_subplot(len(rows), len(steps), row * len(steps) + column + 1, projection="3d")
            if row == 1:
                _draw_mesh(axes, true_nodes[step], n_side, GHOST_COLOR, highlight=False)
            _draw_mesh(axes, nodes[step], n_side, TRUE_COLOR if row == 0 else PREDICTED_COLOR, highlight=True)
            _style_axes(axes, limits, view, first=column == 0)
            if row == 0:
                axes.set_title(f"t = {step * dt:.2f} s", fontsize=9)
            if column == 0 and len(rows) > 1:
                axes.text2D(-0.05, 0.5, labels[row], transform=axes.transAxes, rotation=90, va="center", fontsize=10)
    if title:
        figure.suptitle(title, fontsize=11)
    figure.subplots_adjust(left=0.03 if predicted is None else 0.05, right=0.98, bottom=0.02, top=0.86 if title else 0.92, wspace=0.0, hspace=0.05)
    with atomic_open(path, "wb") as handle:
        figure.savefig(handle, format="png")
    return path


def _check_text_args(title: object, labels: object, view: object) -> None:
    if title is not None and not isinstance(title, str):
        raise TypeError(f"title must be a str or None, got {type(title).__name__}")
    if not isinstance(labels, (tuple, list)) or len(labels) != 2 or not all(isinstance(x, str) for x in labels):
        raise ValueError(f"labels must be two strings (true row, predicted row), got {labels!r}")
    angles = as_real_array(view, "view", "two finite angles (elevation, azimuth) in degrees")
    if angles.shape != (2,):
        raise ValueError(f"view must be two finite angles (elevation, azimuth) in degrees, got {view!r}")


def _as_nodes(Y: np.ndarray, name: str) -> np.ndarray:
    """[T, n², 3] float64 from [T, 3·n²] or [T, n², 3]."""
    array = as_real_array(Y, name, "mesh coordinates [T, 3·n²] or [T, n², 3] in m", finite=False)
    if array.ndim == 2 and array.shape[1] % 3 == 0:
        array = array.reshape(array.shape[0], -1, 3)
    if array.ndim != 3 or array.shape[2] != 3 or array.shape[0] < 1:
        raise ValueError(f"{name} must be [T, 3·n²] or [T, n², 3] mesh coordinates, got shape {np.shape(Y)}")
    try:
        n_side_from_dim(3 * array.shape[1])
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite coordinates")
    return array


def _validated_times(times: Sequence[int], n_frames: int) -> list[int]:
    form = "a non-empty sequence of integer step indices"
    if isinstance(times, (str, bytes)) or not isinstance(times, Sequence | np.ndarray):
        raise ValueError(f"times must be {form}, got {times!r}")
    steps = [check_int(t, "times", expected=form) for t in np.asarray(times, dtype=object).ravel().tolist()]
    if not steps or np.ndim(times) != 1:
        raise ValueError(f"times must be {form}, got {times!r}")
    bad = [t for t in steps if not 0 <= t < n_frames]
    if bad:
        raise ValueError(f"times must lie in [0, {n_frames - 1}] (the trajectory has {n_frames} states), got {bad}")
    return steps


def _cube_limits(points: np.ndarray) -> np.ndarray:
    """[3, 2] axis limits: the bounding box of ``points`` [..., 3] grown to a cube (equal scale)."""
    flat = points.reshape(-1, 3)
    low, high = flat.min(axis=0), flat.max(axis=0)
    center, half = (low + high) / 2, max((high - low).max() / 2, 1e-3) * 1.05
    return np.stack([center - half, center + half], axis=1)


def _draw_mesh(axes, nodes: np.ndarray, n_side: int, color: str, highlight: bool) -> None:
    """Grid lines of one mesh [n², 3]; node k is row k // n_side (0 = free edge), column k % n_side."""
    grid = nodes.reshape(n_side, n_side, 3)
    width = 0.9 if highlight else 0.7
    for line in list(grid) + list(grid.transpose(1, 0, 2)):
        axes.plot(line[:, 0], line[:, 1], line[:, 2], color=color, linewidth=width)
    if highlight:
        top = grid[-1]
        axes.plot(top[:, 0], top[:, 1], top[:, 2], color=HELD_EDGE_COLOR, linewidth=2.2)
        axes.scatter(top[[0, -1], 0], top[[0, -1], 1], top[[0, -1], 2], color=HELD_EDGE_COLOR, s=12, depthshade=False)


def _style_axes(axes, limits: np.ndarray, view: tuple[float, float], first: bool) -> None:
    """Shared cube limits, orthographic camera, grid lines every GRID_SPACING m, no tick labels."""
    axes.set_xlim(*limits[0])
    axes.set_ylim(*limits[1])
    axes.set_zlim(*limits[2])
    axes.set_box_aspect((1, 1, 1), zoom=1.15)
    axes.set_proj_type("ortho")
    axes.view_init(elev=view[0], azim=view[1])
    for axis in (axes.xaxis, axes.yaxis, axes.zaxis):
        axis.set_major_locator(MultipleLocator(GRID_SPACING))
        axis.set_ticklabels([])
        axis.set_tick_params(length=0)
    if first:
        for set_label, name in ((axes.set_xlabel, "X"), (axes.set_ylabel, "Y"), (axes.set_zlabel, "Z")):
            set_label(name, fontsize=8, labelpad=-12)
