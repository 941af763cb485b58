"""Figures of cloth meshes that explain themselves (matplotlib, Agg canvas; pyplot's global state is never touched).

* :func:`plot_mesh_frames`: a PNG strip of 3D views at chosen steps, optionally a predicted row
  over the true mesh in grey, with the error at every shown step.
* :func:`save_episode_gif`: a real-time GIF of one episode in two projections (side Y–Z, front
  X–Z), the goal mesh, time, distance and speed on every frame, the verdict at the end.

Units: meters and seconds throughout; every axis is labelled with its unit.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MultipleLocator

from cloth_gym.data.dataset import n_side_from_dim
from cloth_gym.utils import as_real_array, atomic_open, check_int, check_path, check_real

TRUE_COLOR = "tab:blue"
PREDICTED_COLOR = "tab:orange"
HELD_EDGE_COLOR = "tab:red"
GHOST_COLOR = "0.8"
GOAL_COLOR = "tab:green"
SUCCESS_COLOR = "tab:green"
FAILURE_COLOR = "tab:red"
GRID_SPACING = 0.5  # m, between the grid lines of every panel
# The 3D panels' axes are typed Any: matplotlib types add_subplot(projection="3d") as a 2D Axes and
# mpl_toolkits.mplot3d (Axes3D) has no annotations.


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
            with the true mesh in light grey behind it (e.g. a model's prediction); each of
            its panels then shows the error at that step (mean node distance to the true
            mesh, m) and the caption the mean error over all T states.
        title: figure title (name what is shown: the data, e.g. the oscillation range R, the model).
        dt: control period, s (for the column labels).
        labels: row labels (true, predicted).
        view: (elevation, azimuth) of the 3D camera, degrees.

    The held (top) edge is drawn in red with the two held corners marked; all panels share
    the same axis limits with equal scale and grid lines every 0.5 m (said in the caption; every
    panel's axes are labelled X, Y, Z in m), so motion between frames is visible as is. A legend
    names every colour, the grey mesh included.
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

    errors = None if predicted is None else np.linalg.norm(rows[1] - true_nodes, axis=-1).mean(axis=-1)  # [T], m
    footer = 0.75  # inches for the legend and the caption
    height = 2.2 * len(rows) + (0.4 if title else 0.0) + footer
    figure = Figure(figsize=(max(2.05 * len(steps), 7.5), height), dpi=110)
    FigureCanvasAgg(figure)
    for row, nodes in enumerate(rows):
        for column, step in enumerate(steps):
            axes = figure.add_subplot(len(rows), len(steps), row * len(steps) + column + 1, projection="3d")
            if row == 1:
                _draw_mesh(axes, true_nodes[step], n_side, GHOST_COLOR, highlight=False)
            _draw_mesh(axes, nodes[step], n_side, TRUE_COLOR if row == 0 else PREDICTED_COLOR, highlight=True)
            _style_axes(axes, limits, view)
            if row == 0:
                axes.set_title(f"t = {step * dt:.2f} s", fontsize=9)
            else:
                assert errors is not None  # a second row is drawn only with predicted
                axes.set_title(f"error {errors[step]:.3f} m", fontsize=8, color=PREDICTED_COLOR)
            if column == 0 and len(rows) > 1:
                axes.text2D(-0.05, 0.5, labels[row], transform=axes.transAxes, rotation=90, va="center", fontsize=10)
    if title:
        figure.suptitle(title, fontsize=11)
    handles = [Line2D([], [], color=TRUE_COLOR, label="cloth" if predicted is None else f"{labels[0]} cloth")]
    if predicted is not None:
        handles += [Line2D([], [], color=PREDICTED_COLOR, label=labels[1]),
                    Line2D([], [], color=GHOST_COLOR, label=f"{labels[0]} cloth behind the {labels[1]} (for comparison)")]
    handles.append(Line2D([], [], color=HELD_EDGE_COLOR, linewidth=2.2, marker="o", markersize=4,
                          label="held edge, held corners"))
    caption = f"Grid lines every {GRID_SPACING:g} m, equal scale on X, Y, Z (Z up); t: time since the start, s."
    if errors is not None:
        caption = (f"error: mean distance over the {true_nodes.shape[1]} nodes, {labels[1]} to {labels[0]}, m; "
                   f"mean over all {len(errors)} states {errors.mean():.3f} m. " + caption)
    figure.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False,
                  bbox_to_anchor=(0.5, 0.32 * footer / height))
    figure.text(0.5, 0.06 * footer / height, caption, ha="center", va="bottom", fontsize=7.5)
    figure.subplots_adjust(left=0.03 if predicted is None else 0.05, right=0.96, bottom=footer / height,
                           top=1 - (0.45 if title else 0.2) / height, wspace=0.12, hspace=0.12)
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


def _draw_mesh(axes: Any, nodes: np.ndarray, n_side: int, color: str, highlight: bool) -> None:
    """Grid lines of one mesh [n², 3]; node k is row k // n_side (0 = free edge), column k % n_side."""
    grid = nodes.reshape(n_side, n_side, 3)
    width = 0.9 if highlight else 0.7
    for line in list(grid) + list(grid.transpose(1, 0, 2)):
        axes.plot(line[:, 0], line[:, 1], line[:, 2], color=color, linewidth=width)
    if highlight:
        top = grid[-1]
        axes.plot(top[:, 0], top[:, 1], top[:, 2], color=HELD_EDGE_COLOR, linewidth=2.2)
        axes.scatter(top[[0, -1], 0], top[[0, -1], 1], top[[0, -1], 2], color=HELD_EDGE_COLOR, s=12, depthshade=False)


def _style_axes(axes: Any, limits: np.ndarray, view: tuple[float, float]) -> None:
    """Shared cube limits, orthographic camera, grid lines every GRID_SPACING m, no tick labels, X/Y/Z (m) labels."""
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
    for set_label, name in ((axes.set_xlabel, "X (m)"), (axes.set_ylabel, "Y (m)"), (axes.set_zlabel, "Z (m)")):
        set_label(name, fontsize=6.5, labelpad=-14)


def save_episode_gif(
    meshes: np.ndarray,
    path: str | os.PathLike,
    dt: float = 0.05,
    goal_mesh: np.ndarray | None = None,
    title: str | None = None,
    success: bool | None = None,
    distance_fn: Callable[[np.ndarray, np.ndarray], float] | None = None,
    verdict_detail: str | None = None,
    hold_s: float = 1.5,
    dpi: int = 80,
) -> Path:
    """Save one episode of cloth meshes as a GIF that plays in real time, atomically.

    Two projections side by side, equal scale, fixed limits over the whole episode: the side
    view Y–Z (the plane the task moves in) and the front view X–Z. Every frame shows the time,
    the mean node speed since the previous frame (m/s) and, with a goal, the distance to it.

    Args:
        meshes: the episode, [T+1, 3·n²] (node-major x, y, z) or [T+1, n², 3], m: the state
            after reset and after each of the T steps.
        path: output ``.gif`` file.
        dt: control period, s: each frame lasts ``dt`` (50 ms at 20 Hz), so the GIF plays at
            real time (GIF durations are whole 10 ms; a ``dt`` that is not a multiple is rounded).
        goal_mesh: optional goal [3·n²] or [n², 3], m, drawn dashed in green on every frame.
        title: figure title (name the controller and the task).
        success: the episode's verdict (None: none shown); shown on the last frame, which is
            held ``hold_s`` seconds longer so the verdict can be read.
        distance_fn: ``distance_fn(mesh [n², 3], goal [n², 3]) -> m`` (default: mean node
            distance, the tasks' metric); used only with ``goal_mesh``.
        verdict_detail: optional text after the verdict, e.g. the success criterion.
        hold_s: extra seconds the last frame stays (>= 0); the motion itself is real time.
        dpi: resolution of the frames (the figure is 8 × 4.8 inches).

    Returns the path. Raises ValueError on bad input (shapes, non-finite values, a path
    not ending in ``.gif``, dt <= 0), before writing anything.
    """
    from PIL import Image

    from cloth_gym.utils import atomic_open

    path = check_path(path, "path")
    if path.suffix.lower() != ".gif":
        raise ValueError(f"path must end with .gif, got {str(path)!r}")
    nodes = _as_nodes(meshes, "meshes")
    dt = check_real(dt, "dt", "a finite control period > 0 s", minimum=0.0, strict=True)
    hold_s = check_real(hold_s, "hold_s", "a finite time >= 0 s", minimum=0.0)
    dpi = check_int(dpi, "dpi", minimum=20, expected="an integer >= 20 (dots per inch)")
    goal = None
    if goal_mesh is not None:
        goal = _as_nodes(np.asarray(goal_mesh)[None], "goal_mesh")[0]
        if goal.shape != nodes.shape[1:]:
            raise ValueError(f"goal_mesh must have the shape of one mesh {nodes.shape[1:]}, got {np.shape(goal_mesh)}")
    if success is not None and not isinstance(success, (bool, np.bool_)):
        raise TypeError(f"success must be a bool or None, got {type(success).__name__}")
    if distance_fn is not None and not callable(distance_fn):
        raise TypeError(f"distance_fn must be callable (mesh, goal) -> m, got {type(distance_fn).__name__}")
    for name, text in (("title", title), ("verdict_detail", verdict_detail)):
        if text is not None and not isinstance(text, str):
            raise TypeError(f"{name} must be a str or None, got {type(text).__name__}")
    n_side = n_side_from_dim(3 * nodes.shape[1])

    speeds = np.r_[0.0, np.linalg.norm(np.diff(nodes, axis=0), axis=-1).mean(axis=-1) / dt]  # [T+1], m/s
    distances = None
    if goal is not None:
        measure = distance_fn or (lambda mesh, target: float(np.linalg.norm(mesh - target, axis=-1).mean()))
        distances = np.array([float(measure(mesh, goal)) for mesh in nodes])
        if not np.all(np.isfinite(distances)):
            raise ValueError("distance_fn returned a non-finite distance")
    limits = _cube_limits(np.concatenate([nodes.reshape(-1, 3)] + ([goal] if goal is not None else [])))

    figure = Figure(figsize=(8.0, 4.8), dpi=dpi)
    canvas = FigureCanvasAgg(figure)
    views = (("side view", 1, "Y (m)"), ("front view", 0, "X (m)"))
    panels = []
    for column, (name, horizontal, label) in enumerate(views):
        axes = figure.add_subplot(1, 2, column + 1)
        axes.set_xlim(*limits[horizontal])
        axes.set_ylim(*limits[2])
        axes.set_aspect("equal")
        axes.xaxis.set_major_locator(MultipleLocator(GRID_SPACING))
        axes.yaxis.set_major_locator(MultipleLocator(GRID_SPACING))
        axes.grid(True, color="0.9", linewidth=0.6)
        axes.tick_params(labelsize=7)
        axes.set_xlabel(label, fontsize=8)
        axes.set_ylabel("Z (m)", fontsize=8)
        axes.set_title(f"{name} ({label[0]}–Z)", fontsize=9)
        if goal is not None:
            _grid_lines(axes, goal, n_side, horizontal, color=GOAL_COLOR, linestyle="--", linewidth=0.8)
        lines = _grid_lines(axes, nodes[0], n_side, horizontal, color=TRUE_COLOR, linewidth=0.9)
        (edge,) = axes.plot([], [], color=HELD_EDGE_COLOR, linewidth=2.2, marker="o", markersize=3)
        panels.append((horizontal, lines, edge))
    handles = [Line2D([], [], color=TRUE_COLOR, label="cloth"),
               Line2D([], [], color=HELD_EDGE_COLOR, linewidth=2.2, marker="o", markersize=3, label="held edge (hands)")]
    if goal is not None:
        handles.append(Line2D([], [], color=GOAL_COLOR, linestyle="--", label="goal"))
    figure.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    if title:
        figure.suptitle(title, fontsize=10, y=0.98)
    status = figure.text(0.5, 0.905, "", ha="center", va="top", fontsize=9, family="monospace")
    verdict = figure.text(0.5, 0.085, "", ha="center", va="bottom", fontsize=10, weight="bold")
    figure.subplots_adjust(left=0.08, right=0.98, bottom=0.24, top=0.8, wspace=0.25)

    images = []
    for t, mesh in enumerate(nodes):
        grid = mesh.reshape(n_side, n_side, 3)
        for horizontal, lines, edge in panels:
            for line, points in zip(lines, list(grid) + list(grid.transpose(1, 0, 2))):
                line.set_data(points[:, horizontal], points[:, 2])
            edge.set_data(grid[-1, [0, -1], horizontal] if horizontal == 0 else grid[-1, :, horizontal],
                          grid[-1, [0, -1], 2] if horizontal == 0 else grid[-1, :, 2])
        text = f"t = {t * dt:5.2f} s   mean node speed {speeds[t]:5.3f} m/s"
        if distances is not None:
            text += f"   distance to goal {distances[t]:5.3f} m"
        status.set_text(text)
        if success is not None and t == len(nodes) - 1:
            verdict.set_text(("SUCCESS" if success else "FAILURE") + (f": {verdict_detail}" if verdict_detail else ""))
            verdict.set_color(SUCCESS_COLOR if success else FAILURE_COLOR)
        canvas.draw()
        images.append(Image.fromarray(np.asarray(canvas.buffer_rgba())[:, :, :3].copy()))
    frame_ms = max(10, int(round(dt * 100)) * 10)
    durations = [frame_ms] * len(images)
    durations[-1] += int(round(hold_s * 100)) * 10
    with atomic_open(path, "wb") as handle:
        images[0].save(handle, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0)
    return path


def _grid_lines(axes: Axes, nodes: np.ndarray, n_side: int, horizontal: int, **style: Any) -> list[Line2D]:
    """Draw the mesh [n², 3] as its 2·n grid lines projected on (axis ``horizontal``, Z); returns the lines."""
    grid = nodes.reshape(n_side, n_side, 3)
    return [axes.plot(line[:, horizontal], line[:, 2], **style)[0] for line in list(grid) + list(grid.transpose(1, 0, 2))]
