"""Our cloth's response to the paper's oscillation law next to the authors' released data.

Prints a Markdown table per oscillation range R: bottom-edge travel (peak-to-peak of the
mean position of the bottom row) in Y and Z, the largest rise of the bottom edge relative
to the top edge, ours vs the authors' (from /work/shared/calibration.md), with the held
edge's own Y travel (the same control law drives both), the edge strain (structural
links, length / rest − 1; max and 99th percentile: worst trajectory, mean: average) and
the largest node speed left 3 s after the hands stop.

    python scripts/calibrate_cloth.py --trajectories 5 --seed 0
    python scripts/calibrate_cloth.py --set damping_stiffness=0.02 --set physics_hz=480
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from tqdm import tqdm

from cloth_gym.controls import oscillation_controls, sample_oscillation_params
from cloth_gym.data import AUTHORS_RESPONSE, response_statistics
from cloth_gym.sim import ClothConfig, ClothSim, edge_strain

N_STEPS = 100
REST_CHECK_SECONDS = 3.0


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


def calibrate(config: ClothConfig, n_trajectories: int, seed: int) -> list[dict[str, float]]:
    """One row of statistics per oscillation range (means over ``n_trajectories``)."""
    rng = np.random.default_rng(seed)
    sim = ClothSim(config)
    rows = []
    try:
        progress = tqdm(total=len(AUTHORS_RESPONSE) * n_trajectories, desc="calibration trajectories")
        for range_deg in AUTHORS_RESPONSE:
            stats = []
            for _ in range(n_trajectories):
                params = sample_oscillation_params(rng, range_deg)
                controls = oscillation_controls(params, N_STEPS, dt=config.control_dt)
                meshes, rest_speed, unstable = run_trajectory(sim, controls)
                strain = edge_strain(meshes[1:], config.n_side, config.side_length)
                held_travel_y = np.ptp(meshes[:, -config.n_side:, 1].mean(axis=1))
                stats.append((*bottom_edge_response(meshes), strain.max(),
                              np.abs(strain).mean(), rest_speed, float(unstable),
                              np.quantile(np.abs(strain), 0.99), held_travel_y))
                progress.update()
            mean = np.nanmean(np.asarray(stats), axis=0)
            worst = np.nanmax(np.asarray(stats), axis=0)
            rows.append(dict(range_deg=range_deg, travel_y=mean[0], travel_z=mean[1], rise=mean[2],
                             strain_max=worst[3], strain_mean=mean[4], rest_speed=worst[5],
                             unstable=mean[6], strain_p99=worst[7], held_travel_y=mean[8]))
        progress.close()
    finally:
        sim.close()
    return rows


def markdown_table(rows: list[dict[str, float]]) -> str:
    lines = [
        "| R | held-edge travel Y | travel Y ours / authors | travel Z ours / authors | max rise ours / authors "
        "| max edge strain | 99th pct. strain | mean abs strain | node speed 3 s after stop (m/s) | unstable |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        ref_y, ref_z, ref_rise = AUTHORS_RESPONSE[row["range_deg"]]
        lines.append(
            f"| {row['range_deg']:g}° | {row['held_travel_y']:.2f} | {row['travel_y']:.2f} / {ref_y:.2f} | {row['travel_z']:.2f} / {ref_z:.2f} "
            f"| {row['rise']:.2f} / {ref_rise:.2f} | {100 * row['strain_max']:.1f} % | {100 * row['strain_p99']:.1f} % "
            f"| {100 * row['strain_mean']:.2f} % | {row['rest_speed']:.3f} | {100 * row['unstable']:.0f} % |"
        )
    return "\n".join(lines)


def parse_overrides(pairs: list[str]) -> dict[str, object]:
    """``["name=value", ...]`` -> ClothConfig keyword arguments (values typed like the defaults)."""
    defaults = ClothConfig()
    overrides: dict[str, object] = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or name not in ClothConfig.field_names():
            raise ValueError(f"--set expects name=value with a ClothConfig field name, got {pair!r}")
        default = getattr(defaults, name)
        if isinstance(default, bool):
            overrides[name] = text.lower() in ("1", "true", "yes")
        elif isinstance(default, tuple):
            overrides[name] = tuple(float(v) for v in text.split(","))
        else:
            overrides[name] = type(default)(text)
    return overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trajectories", type=int, default=5, help="trajectories per range (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the oscillation parameters")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override a ClothConfig field (repeatable)")
    args = parser.parse_args()
    if args.trajectories < 1:
        raise ValueError(f"--trajectories must be >= 1, got {args.trajectories}")
    config = ClothConfig(**parse_overrides(args.set))
    rows = calibrate(config, args.trajectories, args.seed)
    changed = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    print(f"\nClothConfig: {changed}\n")
    print(markdown_table(rows))


if __name__ == "__main__":
    main()
