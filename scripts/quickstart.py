"""Quickstart: the project's main job, end to end, in about a minute on 2 cores.

It
1. collects a small oscillation dataset with the PyBullet cloth (2 ranges × 8 trajectories
   × 100 steps at 20 Hz) and saves it as .npz files and in the authors' CSV layout;
2. saves a PNG strip of true cloth frames from one oscillation;
3. fits an advanced CGPDM (d = 3) on 6 trajectories of the R = 30° range, predicts the
   2 held-out trajectories open loop from their control sequences alone, prints the
   paper's error (mean node distance, m) and saves the model and a true-vs-predicted strip.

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
from cgpdm import CGPDM, mean_node_distance

REPO_ROOT = Path(__file__).resolve().parent.parent
QUICKSTART_RANGES_DEG = (30.0, 90.0)
QUICKSTART_N_TRAJECTORIES = 8
N_TRAIN = 6  # of the R = 30° trajectories; the rest are held out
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


def fit_and_predict(dataset: ClothDataset, out_dir: Path, seed: int) -> list[Path]:
    """Fit a CGPDM on the first N_TRAIN trajectories, predict the others open loop."""
    model = CGPDM(latent_dim=3, structure="advanced", seed=seed)
    model.fit(list(dataset.Y[:N_TRAIN]), list(dataset.U[:N_TRAIN]))
    print(f"\nCGPDM fitted on {N_TRAIN} trajectories (R = {dataset.range_deg:g}°): "
          f"{len(model.loss_history)} L-BFGS iterations, final loss {model.loss_history[-1]:.1f}")
    print("\n| held-out trajectory | mean node distance (m) |\n|---|---|")
    for index in range(N_TRAIN, dataset.n_trajectories):
        Y_hat = model.predict(dataset.U[index, :-1])
        print(f"| {index} | {mean_node_distance(dataset.Y[index], Y_hat):.3f} |")
    model_path = out_dir / "cgpdm_r30.pt"
    model.save(model_path)
    times = np.linspace(0, dataset.n_states - 1, N_FRAMES).round().astype(int)
    frames_path = plot_mesh_frames(
        dataset.Y[N_TRAIN], times, out_dir / "cgpdm_prediction.png", predicted=Y_hat,
        title=f"Held-out trajectory {N_TRAIN}: true (top) vs CGPDM open-loop prediction (bottom)",
    )
    return [model_path, frames_path]


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    datasets, written = collect_small_dataset(args.out_dir, args.seed, args.workers)
    print(summary_markdown(datasets))
    showcase = datasets[max(datasets)]  # the widest range moves in both Y and Z
    written.append(save_cloth_frames(showcase, args.out_dir / "cloth_frames.png"))
    if args.docs:
        written.append(save_cloth_frames(showcase, REPO_ROOT / "docs" / "cloth_frames.png"))
    written += fit_and_predict(datasets[min(datasets)], args.out_dir, args.seed)
    print("\nWrote:\n" + "\n".join(f"  {path}" for path in written))


if __name__ == "__main__":
    main()
