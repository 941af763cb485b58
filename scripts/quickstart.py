"""Quickstart: the project's main job, end to end, in about a minute on 2 cores.

For now it
1. collects a small oscillation dataset with the PyBullet cloth (2 ranges × 4 trajectories
   × 100 steps at 20 Hz) and saves it as .npz files and in the authors' CSV layout;
2. saves a PNG strip of true cloth frames from one oscillation.

    python scripts/quickstart.py            # writes under outputs/quickstart/
    python scripts/quickstart.py --docs     # also refreshes the README figure docs/cloth_frames.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cloth_gym.data import (
    ClothDataset,
    collect_datasets,
    export_csv,
    npz_filename,
    save_dataset,
    summary_markdown,
)
from cloth_gym.plotting import plot_mesh_frames

REPO_ROOT = Path(__file__).resolve().parent.parent
QUICKSTART_RANGES_DEG = (30.0, 90.0)
QUICKSTART_N_TRAJECTORIES = 4
N_FRAMES = 9


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out-dir", type=Path, default=REPO_ROOT / "outputs" / "quickstart", help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="base seed of every random choice")
    parser.add_argument("--workers", type=int, default=None, help="processes for data collection (default: all CPUs)")
    parser.add_argument("--docs", action="store_true", help="also write the README figure docs/cloth_frames.png")
    return parser.parse_args(argv)


def collect_small_dataset(out_dir: Path, seed: int, workers: int | None) -> tuple[dict[float, ClothDataset], list[Path]]:
    """Collect the quickstart ranges; save each as .npz and in the authors' CSV layout under ``out_dir/data``."""
    datasets = collect_datasets(QUICKSTART_RANGES_DEG, QUICKSTART_N_TRAJECTORIES, seed, workers=workers)
    written = []
    for range_deg, dataset in datasets.items():
        written.append(save_dataset(dataset, out_dir / "data" / npz_filename(range_deg, dataset.n_side)))
        written.append(export_csv(dataset, out_dir / "data", overwrite=True))
    return datasets, written


def save_cloth_frames(dataset: ClothDataset, path: Path, index: int = 0) -> Path:
    """PNG strip of N_FRAMES true frames of trajectory ``index``, evenly spread over its 5 s."""
    gamma, f_y, f_z = dataset.params[index]
    times = np.linspace(0, dataset.n_states - 1, N_FRAMES).round().astype(int)
    title = (
        f"Simulated cloth, oscillation range R = {dataset.range_deg:g}°: "
        f"γ = {np.rad2deg(gamma):.1f}°, f_Y = {f_y:.2f} Hz, f_Z = {f_z:.2f} Hz (held edge in red, grid 0.5 m)"
    )
    dt = dataset.config.get("collection", {}).get("control_dt_s", 0.05)
    return plot_mesh_frames(dataset.Y[index], times, path, title=title, dt=dt)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    datasets, written = collect_small_dataset(args.out_dir, args.seed, args.workers)
    print(summary_markdown(datasets))
    showcase = datasets[max(datasets)]  # the widest range moves in both Y and Z
    written.append(save_cloth_frames(showcase, args.out_dir / "cloth_frames.png"))
    if args.docs:
        written.append(save_cloth_frames(showcase, REPO_ROOT / "docs" / "cloth_frames.png"))
    print("\nWrote:\n" + "\n".join(f"  {path}" for path in written))


if __name__ == "__main__":
    main()
