"""Collect the paper's oscillation datasets (one compressed .npz per range, optionally the authors' CSV layout).

Example (the paper's setting: 4 ranges × 50 trajectories × 100 steps):

    python scripts/collect_data.py --ranges 30 60 90 120 --n-traj 50 --seed 0 --out-dir data --csv

Writes ``{out-dir}/8x8_rng_swing_{R}_deg.npz`` per range (and, with --csv, the folders
``{out-dir}/8x8_rng_swing_{R}_deg/``, replacing an earlier export there), prints a Markdown
summary table and saves it as ``{out-dir}/collection_summary.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cloth_gym.data import (
    AUTHORS_RESPONSE,
    PAPER_N_STEPS,
    PAPER_N_TRAJECTORIES,
    PAPER_RANGES_DEG,
    collect_dataset,
    export_csv,
    npz_filename,
    save_dataset,
    summary_markdown,
)
from cloth_gym.utils import atomic_open
from cloth_gym import cli

MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ranges", type=cli.real(0.0, 360.0, strict=True, unit="degrees"), nargs="+", default=list(PAPER_RANGES_DEG), help="oscillation ranges R, degrees")
    parser.add_argument("--n-traj", type=cli.integer(1, MAX_COUNT), default=PAPER_N_TRAJECTORIES, help="trajectories per range")
    parser.add_argument("--n-steps", type=cli.integer(1, MAX_COUNT), default=PAPER_N_STEPS, help="control steps per trajectory (20 Hz)")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="base seed")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=Path("data"), help="output folder")
    parser.add_argument("--workers", type=cli.integer(1, MAX_COUNT), default=None, help="processes (default: all CPUs)")
    parser.add_argument("--csv", action="store_true", help="also export the authors' CSV layout")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser.parse_args(argv)


def collect_and_save(ranges: list[float], n_traj: int, seed: int, out_dir: Path, *, n_steps: int, workers: int | None,
                     progress: bool, csv: bool) -> tuple[dict, dict[float, float], list[Path]]:
    """Collect each range, save it (``csv``: also in the authors' layout); returns ({R: dataset},
    {R: wall time s}, written paths)."""
    datasets, wall_times, written = {}, {}, []
    for range_deg in ranges:
        start = time.perf_counter()
        dataset = collect_dataset(range_deg, n_traj, seed, n_steps=n_steps, workers=workers, progress=progress)
        wall_times[dataset.range_deg] = time.perf_counter() - start
        datasets[dataset.range_deg] = dataset
        written.append(save_dataset(dataset, out_dir / npz_filename(range_deg, dataset.n_side)))
        if csv:
            written.append(export_csv(dataset, out_dir, overwrite=True))
    return datasets, wall_times, written


def reference_table(ranges: list[float]) -> str:
    rows = [f"| {r:g} | 51 | {y:.2f} | {z:.2f} | {rise:.2f} |" for r, (y, z, rise) in AUTHORS_RESPONSE.items() if r in ranges]
    if not rows:
        return ""
    header = "| R [deg] | P | bottom-edge travel Y [m] | bottom-edge travel Z [m] | rise [m] |\n|---|---|---|---|---|"
    return "Authors' release, for comparison (docs/simulator.md):\n\n" + header + "\n" + "\n".join(rows)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    start = time.perf_counter()
    datasets, wall_times, written = collect_and_save(args.ranges, args.n_traj, args.seed, args.out_dir,
                                                     n_steps=args.n_steps, workers=args.workers,
                                                     progress=not args.no_progress, csv=args.csv)
    total = time.perf_counter() - start
    report = "\n\n".join(
        part for part in (
            summary_markdown(datasets, wall_times),
            f"Total wall time: {total:.1f} s ({sum(d.n_trajectories for d in datasets.values())} trajectories "
            f"× {args.n_steps} steps, workers = {args.workers or 'all CPUs'}, seed = {args.seed}).",
            reference_table(list(datasets)),
        ) if part
    )
    print(report)
    summary_path = args.out_dir / "collection_summary.md"
    with atomic_open(summary_path, "w") as handle:
        handle.write(report + "\n")
    print("\nWrote:\n" + "\n".join(f"  {path}" for path in written + [summary_path]))


if __name__ == "__main__":
    main()
