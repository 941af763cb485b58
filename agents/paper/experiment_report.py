"""Tables and figures of the paper's experiments from a sweep (:mod:`agents.paper.experiments`).

Table cells are ``mean ± half width`` of the Student-t 95 % interval over all errors of the
cell (draws × test trajectories; :func:`agents.loop.stats.mean_ci`); the CSV also holds the
interval over the per-draw means and the advanced-vs-naive two-sided t-test (independent
samples, equal variances, as the paper's Statannotations ``t-test_ind``) with the paper's
stars. Figures are PNGs drawn on Agg canvases (pyplot's global state is never touched),
written atomically; the animation is a GIF (matplotlib animation, pillow writer).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.artist import Artist
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from agents.loop.stats import mean_ci
from agents.paper.experiments import MODEL_LABELS
from agents.paper.stats import ttest
from cloth_gym.utils import as_real_array, atomic_open

__all__ = [
    "PAPER_TABLE1",
    "plot_boxplots",
    "plot_latents",
    "plot_loss_curves",
    "row_label",
    "save_prediction_gif",
    "summarise",
    "summary_markdown",
    "write_summary_csv",
]

RANGES_DEG = (30.0, 60.0, 90.0, 120.0)
# The paper's Table 1 (mean error, m, ± 95 % CI), typed from the paper for comparison; None = ND.
_PAPER_ROWS: dict[str, list[tuple[float, float] | None]] = {
    "Sim [5]": [(0.15, 0.02), (0.33, 0.06), (0.17, 0.02), (0.27, 0.05), (0.21, 0.02), (0.29, 0.06), (0.24, 0.03), (0.41, 0.07)],
    "Sim [10]": [(0.06, 0.01), (0.13, 0.04), (0.09, 0.02), (0.13, 0.03), (0.11, 0.02), (0.14, 0.03), (0.16, 0.02), (0.32, 0.06)],
    "Sim [15]": [(0.05, 0.01), (0.07, 0.03), (0.06, 0.01), (0.10, 0.03), (0.10, 0.02), (0.15, 0.04), (0.18, 0.02), (0.25, 0.06)],
    "Sim [20]": [(0.04, 0.01), (0.07, 0.02), (0.07, 0.01), (0.08, 0.03), (0.12, 0.02), (0.15, 0.04), (0.17, 0.02), (0.30, 0.06)],
    "Real [9]": [(0.11, 0.02), (0.18, 0.06), (0.09, 0.01), (0.22, 0.07), (0.14, 0.04), (0.31, 0.03), None, None],
}
PAPER_TABLE1: dict[tuple[str, float, str], tuple[float, float] | None] = {
    (row, r, structure): cells[2 * i + j]
    for row, cells in _PAPER_ROWS.items()
    for i, r in enumerate(RANGES_DEG)
    for j, structure in enumerate(("advanced", "naive"))
}
_ROW_PREFIX = {"sim": "Sim", "mocap": "Noisy mocap"}
_MODEL_COLORS = {"advanced": "tab:blue", "naive": "tab:orange", "best": "tab:green", "pca_linear": "tab:gray"}


def row_label(experiment: str, n_train: int) -> str:
    """``"Sim [5]"``, ``"Noisy mocap [9]"``: the table row of an experiment and training size."""
    return f"{_ROW_PREFIX.get(experiment, experiment)} [{n_train}]"


def summarise(grouped: dict[tuple[str, int, float, str], np.ndarray]) -> list[dict]:
    """One record per (experiment, n_train, R, model) of :func:`agents.paper.experiments.group_errors`.

    Keys: ``experiment``, ``row``, ``n_train``, ``range_deg``, ``model``, ``n_draws``,
    ``n_errors``, ``mean``, ``ci95`` (t interval over all errors), ``ci95_draw_means``,
    ``median``, and on ``advanced`` records with a ``naive`` partner ``t_statistic``,
    ``p_value``, ``stars`` (advanced vs naive, independent two-sided t-test).
    """
    records = []
    for (experiment, n_train, range_deg, model), errors in sorted(grouped.items()):
        overall, draw_means = mean_ci(errors), mean_ci(errors.mean(axis=1))
        record = {
            "experiment": experiment, "row": row_label(experiment, n_train), "n_train": n_train,
            "range_deg": range_deg, "model": model, "n_draws": errors.shape[0], "n_errors": errors.size,
            "mean": overall.mean, "ci95": overall.half_width, "ci95_draw_means": draw_means.half_width,
            "median": float(np.median(errors)),
        }
        partner = grouped.get((experiment, n_train, range_deg, "naive"))
        if model == "advanced" and partner is not None and errors.size > 1 and partner.size > 1:
            test = ttest(errors, partner)
            record.update(t_statistic=test.statistic, p_value=test.p_value, stars=test.stars)
        records.append(record)
    return records


def write_summary_csv(records: Sequence[dict], path: str | os.PathLike) -> Path:
    """The records of :func:`summarise` as a CSV (one line each), atomically."""
    columns = ["experiment", "row", "n_train", "range_deg", "model", "n_draws", "n_errors", "mean", "ci95",
               "ci95_draw_means", "median", "t_statistic", "p_value", "stars"]
    with atomic_open(path, "w") as handle:
        writer = csv.DictWriter(handle, columns, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        for record in records:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in record.items()})
    return Path(path)


def _ordered_rows(records: Sequence[dict]) -> list[str]:
    keyed = {(0 if r["experiment"] == "sim" else 1, r["experiment"], r["n_train"]): r["row"] for r in records}
    return [keyed[key] for key in sorted(keyed)]


def _cell(record: dict | None, digits: int) -> str:
    if record is None:
        return "—"
    if abs(record["mean"]) < 0.05:
        digits += 1  # small errors (e.g. the mocap row) get one more decimal
    half = record["ci95"]
    return f"{record['mean']:.{digits}f} ± {half:.{digits}f}" if math.isfinite(half) else f"{record['mean']:.{digits}f}"


def _grid_table(records: Sequence[dict], models: Sequence[str], ranges: Sequence[float], digits: int,
                extra_rows: dict[str, list[str]] | None = None) -> str:
    index = {(r["row"], r["range_deg"], r["model"]): r for r in records}
    header = ["exp."] + [f"R={r:g} {MODEL_LABELS[m]}" for r in ranges for m in models]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in _ordered_rows(records):
        cells = [_cell(index.get((row, r, m)), digits) for r in ranges for m in models]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    for row, cells in (extra_rows or {}).items():
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _paper_table(ranges: Sequence[float]) -> str:
    header = ["exp."] + [f"R={r:g} {m}" for r in ranges for m in ("advanced", "naive")]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in _PAPER_ROWS:
        cells = []
        for r in ranges:
            for m in ("advanced", "naive"):
                value = PAPER_TABLE1.get((row, r, m))
                cells.append("ND" if value is None else f"{value[0]:.2f} ± {value[1]:.2f}")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _stars_table(records: Sequence[dict], ranges: Sequence[float]) -> str:
    index = {(r["row"], r["range_deg"]): r for r in records if "p_value" in r}
    header = ["exp."] + [f"R={r:g}" for r in ranges]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in _ordered_rows(records):
        cells = []
        for r in ranges:
            rec = index.get((row, r))
            if rec is None:
                cells.append("—")
                continue
            lower = "advanced" if rec["t_statistic"] < 0 else "naive"
            cells.append(f"{rec['stars']} (p = {rec['p_value']:.2g}, {lower} lower)")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_markdown(records: Sequence[dict], digits: int = 2, notes: str = "") -> str:
    """Markdown: our table in the paper's layout, the paper's Table 1, the t-test stars, the extra columns."""
    ranges = sorted({r["range_deg"] for r in records} | set(RANGES_DEG))
    models_present = {r["model"] for r in records}
    parts = [
        "## Mean open-loop prediction error (m, ± 95 % CI), this library\n",
        _grid_table(records, ("advanced", "naive"), ranges, digits),
        "\nCells: mean over all (training draw, test trajectory) errors ± half width of the "
        "Student-t 95 % interval over those errors (n = draws × tests, treated as independent; "
        "the CSV also has the interval over the per-draw means, `ci95_draw_means`). "
        "'—': not run. Errors below 0.05 m are shown with one more decimal.\n",
        "## The paper's Table 1 (Amadio et al., mean error in m ± 95 % CI)\n",
        _paper_table(ranges),
        "\n## Advanced vs naive: two-sided t-test (independent, equal variances), the paper's stars\n",
        "ns: p > 0.05, \\*: p ≤ 0.05, \\*\\*: p ≤ 1e-2, \\*\\*\\*: p ≤ 1e-3, \\*\\*\\*\\*: p ≤ 1e-4\n",
        _stars_table(records, ranges),
    ]
    extra = [m for m in ("best", "pca_linear") if m in models_present]
    if extra:
        parts += ["\n## Extra columns: the project's best model and the PCA + linear yardstick (same protocol)\n",
                  _grid_table(records, extra, ranges, digits)]
    if notes:
        parts += ["\n" + notes.strip()]
    return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------- figures


def _new_figure(width: float, height: float, dpi: int = 110) -> Figure:
    figure = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(figure)
    return figure


def _save_png(figure: Figure, path: str | os.PathLike) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"path must end with .png, got {str(path)!r}")
    with atomic_open(path, "wb") as handle:
        figure.savefig(handle, format="png")
    return path


def plot_boxplots(grouped: dict[tuple[str, int, float, str], np.ndarray], experiment: str, path: str | os.PathLike,
                  models: Sequence[str] = ("advanced", "naive"), title: str | None = None) -> Path:
    """The paper's boxplot figure: one panel per R, boxes per training size and model,
    means as red triangles, advanced-vs-naive t-test stars above each pair."""
    keys = [k for k in grouped if k[0] == experiment and k[3] in models]
    if not keys:
        raise ValueError(f"no results for experiment {experiment!r} and models {tuple(models)}")
    ranges = sorted({k[2] for k in keys})
    sizes = sorted({k[1] for k in keys})
    figure = _new_figure(max(3.2 * len(ranges) + 0.6, 6.5), 3.6)
    width = 0.8 / len(models)
    for panel, r in enumerate(ranges):
        axes = figure.add_subplot(1, len(ranges), panel + 1)
        top = 0.0
        for i, size in enumerate(sizes):
            for j, model in enumerate(models):
                errors = grouped.get((experiment, size, r, model))
                if errors is None:
                    continue
                x = i + (j - (len(models) - 1) / 2) * width
                box = axes.boxplot(errors.reshape(-1), positions=[x], widths=width * 0.85, patch_artist=True,
                                   showfliers=True, flierprops={"markersize": 2})
                box["boxes"][0].set_facecolor(_MODEL_COLORS.get(model, "white"))
                box["boxes"][0].set_alpha(0.6)
                axes.plot([x], [errors.mean()], marker="^", color="red", markersize=5, zorder=5)
                top = max(top, float(errors.max()))
            first, second = (grouped.get((experiment, size, r, m)) for m in ("advanced", "naive"))
            if first is not None and second is not None and first.size > 1 and second.size > 1 \
                    and {"advanced", "naive"} <= set(models):
                stars = ttest(first, second).stars
                height = max(float(first.max()), float(second.max()))
                axes.text(i, height * 1.04, stars, ha="center", va="bottom", fontsize=8)
        axes.set_xticks(range(len(sizes)), [str(s) for s in sizes])
        axes.set_xlim(-0.6, len(sizes) - 0.4)
        axes.set_ylim(0, top * 1.15 if top > 0 else 1)
        axes.set_title(f"R = {r:g}°", fontsize=10)
        axes.set_xlabel("training sequences")
        if panel == 0:
            axes.set_ylabel("mean node distance [m]")
    handles = [axes.plot([], [], "s", color=_MODEL_COLORS.get(m, "k"), alpha=0.6, label=MODEL_LABELS[m])[0]
               for m in models]
    handles.append(axes.plot([], [], "^", color="red", label="mean")[0])
    figure.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.92), fontsize=8, ncol=len(handles),
                  frameon=False)
    figure.suptitle(title or f"Open-loop test errors ({experiment})", fontsize=11)
    figure.subplots_adjust(left=0.07, right=0.99, bottom=0.15, top=0.76, wspace=0.3)
    return _save_png(figure, path)


def plot_latents(train_latents: np.ndarray, test_latents: np.ndarray, path: str | os.PathLike,
                 title: str = "Latent trajectories") -> Path:
    """3-D plot of training latents [P, N, d≥3] (grey) and predicted test latents [B, T+1, d≥3] (colour)."""
    figure = _new_figure(5.2, 4.6)
    axes = figure.add_subplot(1, 1, 1, projection="3d")
    for i, X in enumerate(np.asarray(train_latents)):
        if np.all(np.isfinite(X)):
            axes.plot(X[:, 0], X[:, 1], X[:, 2], color="0.6", linewidth=0.8, label="training" if i == 0 else None)
    colors = [f"C{k}" for k in range(10)]
    for i, X in enumerate(np.asarray(test_latents)):
        axes.plot(X[:, 0], X[:, 1], X[:, 2], color=colors[i % 10], linewidth=1.2,
                  label="predicted (test)" if i == 0 else None)
        axes.scatter([X[0, 0]], [X[0, 1]], [X[0, 2]], color="k", s=12)
    axes.set_xlabel("x₁")
    axes.set_ylabel("x₂")
    axes.set_zlabel("x₃")
    axes.legend(fontsize=8, loc="upper left")
    figure.suptitle(title, fontsize=8)
    return _save_png(figure, path)


def plot_loss_curves(curves: dict[str, np.ndarray], path: str | os.PathLike,
                     title: str = "Training objective (L-BFGS)") -> Path:
    """Loss vs iteration, one line per label; the y axis is the objective per training point offset
    to its final value (log scale), so fits of different sizes share one panel."""
    figure = _new_figure(6.0, 3.6)
    axes = figure.add_subplot(1, 1, 1)
    for label, history in curves.items():
        history = as_real_array(history, f"curves[{label!r}]", "a loss history [n]", finite=False)
        if history.size < 2:
            continue
        axes.plot(np.arange(history.size), history - history.min() + 1.0, label=label, linewidth=1.0)
    axes.set_yscale("log")
    axes.set_xlabel("iteration")
    axes.set_ylabel("loss − final loss + 1")
    if axes.get_lines():
        axes.legend(fontsize=7, ncol=2)
    else:  # e.g. only closed-form fits (PCA + linear): no iterations to show
        axes.text(0.5, 0.5, "no iterative fits", ha="center", va="center", transform=axes.transAxes)
    axes.set_title(title, fontsize=10)
    figure.tight_layout()
    return _save_png(figure, path)


def save_prediction_gif(Y_true: np.ndarray, Y_pred: np.ndarray, path: str | os.PathLike, dt: float = 0.05,
                        every: int = 2, fps: int = 10, title: str = "true vs predicted cloth") -> Path:
    """Animated GIF: true (blue) and predicted (orange) meshes [T, 3·n²] side by side, atomically."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"path must end with .gif, got {str(path)!r}")
    true_nodes = np.asarray(Y_true, dtype=np.float64).reshape(len(Y_true), -1, 3)
    pred_nodes = np.asarray(Y_pred, dtype=np.float64).reshape(len(Y_pred), -1, 3)
    if true_nodes.shape != pred_nodes.shape:
        raise ValueError(f"Y_pred must have the shape of Y_true {true_nodes.shape}, got {pred_nodes.shape}")
    n_side = int(round(math.sqrt(true_nodes.shape[1])))
    both = np.concatenate([true_nodes, pred_nodes]).reshape(-1, 3)
    centre, half = (both.max(0) + both.min(0)) / 2, (both.max(0) - both.min(0)).max() / 2 + 0.05
    figure = _new_figure(6.4, 3.4, dpi=70)
    panels = [figure.add_subplot(1, 2, k + 1, projection="3d") for k in range(2)]
    frames = list(range(0, len(true_nodes), every))

    def draw(frame: int) -> list[Artist]:
        for axes, nodes, color, name in zip(panels, (true_nodes, pred_nodes), ("tab:blue", "tab:orange"),
                                            ("true", "predicted")):
            axes.cla()
            grid = nodes[frame].reshape(n_side, n_side, 3)
            axes.plot_wireframe(grid[..., 0], grid[..., 1], grid[..., 2], color=color, linewidth=0.8)
            for k in range(3):
                getattr(axes, f"set_{'xyz'[k]}lim")(centre[k] - half, centre[k] + half)
            axes.set_box_aspect((1, 1, 1))
            axes.view_init(18, -38)
            axes.set_title(f"{name}, t = {frame * dt:.2f} s", fontsize=9)
            axes.set_xticklabels([])
            axes.set_yticklabels([])
            axes.set_zticklabels([])
        return []

    figure.suptitle(title, fontsize=10)
    animation = FuncAnimation(figure, draw, frames=frames, blit=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.gif")
    try:
        animation.save(tmp, writer=PillowWriter(fps=fps))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def markdown_to_file(text: str, path: str | os.PathLike) -> Path:
    """Write Markdown text atomically."""
    with atomic_open(path, "w") as handle:
        handle.write(text)
    return Path(path)

