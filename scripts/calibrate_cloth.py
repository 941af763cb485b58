"""Our cloth's response to the paper's oscillation law next to the authors' released data.

Prints a Markdown table per oscillation range R: bottom-edge travel (peak-to-peak of the
mean position of the bottom row) in Y and Z, the largest rise of the bottom edge relative
to the top edge, ours vs the authors' (docs/simulator.md), with the held
edge's own Y travel (the same control law drives both), the edge strain (structural
links, length / rest − 1; max and 99th percentile: worst trajectory, mean: average) and
the largest node speed left 3 s after the hands stop. The ratio columns (ours / authors')
are checked against the ±15 % target of the air-drag calibration.

    python scripts/calibrate_cloth.py                      # 30 trajectories per range, defaults
    python scripts/calibrate_cloth.py --set air_drag=0 --set damping_stiffness=0.012   # undamped
    python scripts/calibrate_cloth.py --set physics_hz=1200                             # rate check
    python scripts/calibrate_cloth.py --out docs/calibration.md   # also write the Markdown to a file
"""

from __future__ import annotations

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from tqdm import tqdm

from cloth_gym import cli
from cloth_gym.controls import oscillation_controls, sample_oscillation_params
from cloth_gym.data import AUTHORS_RESPONSE, response_statistics
from cloth_gym.sim import ClothConfig, ClothSim, edge_strain
from cloth_gym.utils import atomic_open, field_overrides, show_progress

N_STEPS = 100
REST_CHECK_SECONDS = 3.0
TARGET = 0.15  # ± relative deviation from the authors' response (air-drag issue)


MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def bottom_edge_response(meshes: np.ndarray) -> tuple[float, float, float]:
    """(travel Y, travel Z, max rise) in m of a trajectory ``meshes`` [T, n_nodes, 3]."""
    stats = response_statistics(meshes.reshape(1, meshes.shape[0], -1))
    return float(stats["travel_y"][0]), float(stats["travel_z"][0]), float(stats["rise"][0])


def run_trajectory(sim: ClothSim, controls: np.ndarray) -> tuple[np.ndarray, float, bool]:
    """Apply (ΔY, ΔZ) ``controls`` [N, 2], then hold still. Returns meshes [N+1, n, 3],
    the largest node speed (m/s) over the last control period of the hold, and instability."""
    meshes = [sim.reset()]
    for du in controls:
        meshes.append(sim.step(np.array([0.0, du[0], du[1]])))
        if sim.unstable:
            return np.asarray(meshes), float("nan"), True
    previous = meshes[-1]
    for _ in range(int(round(REST_CHECK_SECONDS * sim.config.control_hz))):
        current = sim.step(np.zeros(3))
        speed = float(np.linalg.norm(current - previous, axis=1).max() * sim.config.control_hz)
        previous = current
    return np.asarray(meshes), speed, sim.unstable


def trajectory_statistics(config: ClothConfig, range_deg: float, seeds: list[int]) -> list[tuple[float, ...]]:
    """Statistics of one trajectory per seed (its oscillation parameters come from the seed)."""
    rows = []
    with ClothSim(config) as sim:
        for seed in seeds:
            params = sample_oscillation_params(np.random.default_rng(seed), range_deg)
            controls = oscillation_controls(params, N_STEPS, dt=config.control_dt)
            meshes, rest_speed, unstable = run_trajectory(sim, controls)
            strain = edge_strain(meshes[1:], config.n_side, config.side_length)
            held_travel_y = np.ptp(meshes[:, -config.n_side:, 1].mean(axis=1))
            rows.append((*bottom_edge_response(meshes), strain.max(), np.abs(strain).mean(), rest_speed,
                         float(unstable), np.quantile(np.abs(strain), 0.99), held_travel_y))
    return rows


def calibrate(config: ClothConfig, n_trajectories: int, seed: int, workers: int = 2) -> list[dict[str, float]]:
    """One row of statistics per oscillation range (means over ``n_trajectories``; seeded, so the
    same numbers with any ``workers``)."""
    seeds = np.random.SeedSequence(seed).generate_state(n_trajectories).tolist()
    chunks = [seeds[i::workers] for i in range(workers) if seeds[i::workers]]
    jobs = [(range_deg, chunk) for range_deg in AUTHORS_RESPONSE for chunk in chunks]
    results: dict[float, list[tuple[float, ...]]] = {r: [] for r in AUTHORS_RESPONSE}
    with ProcessPoolExecutor(max_workers=workers) as pool, \
            tqdm(total=len(jobs), desc="calibration (range × worker chunk)", disable=not show_progress(True)) as progress:
        futures = [(range_deg, pool.submit(trajectory_statistics, config, range_deg, chunk))
                   for range_deg, chunk in jobs]
        for range_deg, future in futures:
            results[range_deg].extend(future.result())
            progress.update()
    rows = []
    for range_deg, stats in results.items():
        mean = np.nanmean(np.asarray(stats), axis=0)
        worst = np.nanmax(np.asarray(stats), axis=0)
        rows.append(dict(range_deg=range_deg, travel_y=mean[0], travel_z=mean[1], rise=mean[2],
                         strain_max=worst[3], strain_mean=mean[4], rest_speed=worst[5],
                         unstable=mean[6], strain_p99=worst[7], held_travel_y=mean[8]))
    return rows


def calibration_table(rows: list[dict[str, float]]) -> str:
    """The calibration rows beside the authors' response (Markdown), with the worst deviation below."""
    lines = [
        "| R | held-edge travel Y (m) | travel Y ours / authors (ratio) | travel Z ours / authors (ratio) "
        "| max rise ours / authors (ratio) | max edge strain | 99th pct. strain | mean abs strain "
        "| node speed 3 s after stop (m/s) | unstable |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        cells = []
        for key, ref in zip(("travel_y", "travel_z", "rise"), AUTHORS_RESPONSE[row["range_deg"]]):
            ratio = row[key] / ref
            flag = "" if abs(ratio - 1) <= TARGET else " ✗"
            cells.append(f"{row[key]:.2f} / {ref:.2f} ({ratio:.2f}{flag})")
        lines.append(
            f"| {row['range_deg']:g}° | {row['held_travel_y']:.2f} | {' | '.join(cells)} "
            f"| {100 * row['strain_max']:.1f} % | {100 * row['strain_p99']:.1f} % "
            f"| {100 * row['strain_mean']:.2f} % | {row['rest_speed']:.3f} | {100 * row['unstable']:.0f} % |"
        )
    worst = max(abs(row[key] / ref - 1) for row in rows
                for key, ref in zip(("travel_y", "travel_z", "rise"), AUTHORS_RESPONSE[row["range_deg"]]))
    verdict = "within" if worst <= TARGET else "OUTSIDE"
    lines.append(f"\nWorst deviation from the authors' response: {100 * worst:.1f} % ({verdict} ±{100 * TARGET:.0f} %).")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trajectories", type=cli.integer(1, MAX_COUNT), default=30, help="trajectories per range (default 30)")
    parser.add_argument("--workers", type=cli.integer(1, MAX_COUNT), default=2, help="worker processes (default 2)")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="seed of the oscillation parameters")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override a ClothConfig field (repeatable)")
    parser.add_argument("--out", type=cli.output_file(), default=None, metavar="PATH",
                        help="also write the printed Markdown (config line and table) to PATH (atomically)")
    args = parser.parse_args(argv)
    with cli.checking(parser), cli.about("--set"):
        config = ClothConfig(**field_overrides(ClothConfig, args.set, "--set"))
    rows = calibrate(config, args.trajectories, args.seed, args.workers)
    changed = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    text = (f"ClothConfig: {changed}\n\n{args.trajectories} trajectories per range, seed {args.seed}.\n\n"
            f"{calibration_table(rows)}\n")
    print(f"\n{text}", end="")
    if args.out is not None:
        with atomic_open(args.out, "w") as handle:
            handle.write(text)


if __name__ == "__main__":
    main()
