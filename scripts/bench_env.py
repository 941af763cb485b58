"""Control steps per second and reset time: raw PyBullet vs ClothSim vs the Gymnasium env vs vector envs.

Prints a Markdown table. Every row drives the same cloth with the paper's oscillation law
(R = 90°, A = 0.1 m per step), once with the default drag-damped cloth and once with air drag
off (``air_drag=0, damping_stiffness=0.012``, the earlier undamped cloth), side by side:

- raw PyBullet: per control step ``substeps`` × (move both anchor bodies +
  stepSimulation) and one getMeshData — the floor any wrapper must pay;
- ClothSim.step, with a reset every 100 steps (one episode);
- ``gym.make("cloth_gym/ClothDynamics-v0")`` (episodes of 100 steps, resets included);
- SyncVectorEnv / AsyncVectorEnv with 2 and 4 envs (total and per-env rates; default cloth only);
- ``ClothSim.reset()``: mean wall time over 200 resets (the rest shape is cached, so a reset
  rebuilds the world: cloth, hands, anchors and, with drag, the proxies).

Targets (air-drag issue): ≥ 500 control steps/s on one core at defaults, env overhead over raw
stepping of the same cloth ≤ 20 %, reset ≤ 15 ms. Run with ``OMP_NUM_THREADS=1`` on a quiet machine.

"time/step vs raw" is the time per control step relative to the raw row (the overhead ratio).
Wall-clock rates depend on what else runs on the machine; the CPU-time column (this
process only, so not for AsyncVectorEnv) is less sensitive to that.

A second table compares cloths by the CPU time of raw PyBullet stepping (the cost of the cloth
itself), each as a rate ratio to the raw cloth without drag or spring damping
(``air_drag=0, damping_stiffness=0``) in the same process: the undamped cloth, the default and
any candidates (``--set``, ``--candidate``), interleaved round by round after a warm-up round,
best of ``--repeats`` rounds per cloth; both raw stepping and ``ClothSim.step`` (only the latter
moves the proxies of ``drag_nodes="alternating"``, so compare that column for it). ``--ratios-only`` prints only that table.

    OMP_NUM_THREADS=1 python scripts/bench_env.py --steps 2000 --seed 0
    OMP_NUM_THREADS=1 python scripts/bench_env.py --ratios-only --set drag_nodes=all --set damping_stiffness=0
    OMP_NUM_THREADS=1 python scripts/bench_env.py --ratios-only --out docs/cloth_speed.md \
        --candidate "drag_nodes=all damping_stiffness=0" --candidate "damping_stiffness=0"
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import pybullet
from tqdm import tqdm

from cloth_gym.controls import oscillation_controls, sample_oscillation_params
from cloth_gym.sim import ClothConfig, ClothSim
from cloth_gym.utils import atomic_open, cli_int, field_overrides, show_progress

EPISODE_STEPS = 100
ENV_ID = "cloth_gym/ClothDynamics-v0"
RAW_CLOTH = dict(air_drag=0.0, damping_stiffness=0.0)  # the reference of the ratio table
UNDAMPED_CLOTH = dict(air_drag=0.0, damping_stiffness=0.012)  # the cloth before air drag


def episode_controls(seed: int, config: ClothConfig) -> np.ndarray:
    """(ΔY, ΔZ) [EPISODE_STEPS, 2] of one oscillation-law trajectory."""
    params = sample_oscillation_params(np.random.default_rng(seed), 90.0)
    return oscillation_controls(params, EPISODE_STEPS, dt=config.control_dt)


def timed(run: Callable[[], int]) -> tuple[float, float, int]:
    """(wall s, this process's CPU s, env steps done) of ``run()``."""
    wall, cpu = time.perf_counter(), time.process_time()
    n = run()
    return time.perf_counter() - wall, time.process_time() - cpu, n


def raw_stepper(sim: ClothSim, n_steps: int, controls: np.ndarray, progress: bool = True) -> Callable[[], int]:
    """``run()`` that drives ``sim``'s PyBullet world directly for ``n_steps`` control steps from
    its current state (``substeps`` × (move both hands + stepSimulation) + one getMeshData each)."""
    client, cloth_id, bodies = sim.bullet_handles
    substeps, offsets = sim.config.substeps, (-0.5 * sim.config.side_length, 0.5 * sim.config.side_length)

    def run() -> int:
        ee = sim.ee_position
        for t in tqdm(range(n_steps), desc="raw pybullet", leave=False, disable=not show_progress(progress)):
            delta = np.array([0.0, *controls[t % EPISODE_STEPS]])
            for i in range(1, substeps + 1):
                point = ee + delta * (i / substeps)
                for body, dx in zip(bodies, offsets):
                    client.resetBasePositionAndOrientation(
                        body, (point[0] + dx, point[1], point[2]), (0.0, 0.0, 0.0, 1.0))
                client.stepSimulation()
            ee = ee + delta
            client.getMeshData(cloth_id, -1, flags=pybullet.MESH_DATA_SIMULATION_MESH)
        return n_steps

    return run


def bench_raw(n_steps: int, controls: np.ndarray, config: ClothConfig) -> tuple[float, float, int]:
    sim = ClothSim(config)
    try:
        return timed(raw_stepper(sim, n_steps, controls))
    finally:
        sim.close()


def cloth_ratios(configs: dict[str, ClothConfig], n_steps: int, controls: np.ndarray,
                 repeats: int) -> dict[str, dict[str, float]]:
    """Best (least) CPU seconds of ``n_steps`` control steps per cloth, raw PyBullet stepping
    (``"raw"``) and ``ClothSim.step`` (``"sim"``, which alone moves ``drag_nodes="alternating"``
    proxies), the cloths and both kinds interleaved round by round (each run starts from a reset)
    after one warm-up round."""
    sims = {label: ClothSim(config) for label, config in configs.items()}
    best = {label: {"raw": float("inf"), "sim": float("inf")} for label in configs}
    try:
        for round_ in tqdm(range(repeats + 1), desc="interleaved rounds", leave=False, disable=not show_progress(True)):
            for label, sim in sims.items():
                for kind in ("raw", "sim"):
                    sim.reset()
                    run = raw_stepper(sim, n_steps, controls, progress=False) if kind == "raw" else \
                        sim_stepper(sim, n_steps, controls)
                    _, cpu, _ = timed(run)
                    if round_ > 0:  # round 0 warms up
                        best[label][kind] = min(best[label][kind], cpu)
    finally:
        for sim in sims.values():
            sim.close()
    return best


def sim_stepper(sim: ClothSim, n_steps: int, controls: np.ndarray) -> Callable[[], int]:
    """``run()`` of ``n_steps`` ``sim.step`` calls from its current state (no resets)."""
    def run() -> int:
        for t in range(n_steps):
            sim.step(np.array([0.0, *controls[t % EPISODE_STEPS]]))
        return n_steps

    return run


def ratio_table(configs: dict[str, ClothConfig], best: dict[str, dict[str, float]], n_steps: int) -> str:
    """Markdown table of ``cloth_ratios``: CPU steps/s and rate ratios to the first cloth's raw stepping."""
    reference = next(iter(best.values()))["raw"]
    defaults = ClothConfig()
    lines = ["| cloth | fields (vs default) | drag proxies | raw steps/s (CPU) | raw rate vs raw cloth "
             "| ClothSim.step steps/s (CPU) | ClothSim.step rate vs raw cloth's raw rate |",
             "|---|---|---|---|---|---|---|"]
    for label, config in configs.items():
        changed = ", ".join(f"{name}={getattr(config, name)!r}" for name in ClothConfig.field_names()
                            if getattr(config, name) != getattr(defaults, name)) or "(default)"
        raw, sim = best[label]["raw"], best[label]["sim"]
        lines.append(f"| {label} | {changed} | {len(config.drag_node_indices)} | {n_steps / raw:.0f} "
                     f"| {reference / raw:.2f}× | {n_steps / sim:.0f} | {reference / sim:.2f}× |")
    return "\n".join(lines)


def bench_sim(n_steps: int, controls: np.ndarray, config: ClothConfig) -> tuple[float, float, int]:
    sim = ClothSim(config)

    def run() -> int:
        for t in tqdm(range(n_steps), desc="ClothSim", leave=False, disable=not show_progress(True)):
            if t % EPISODE_STEPS == 0:
                sim.reset()
            sim.step(np.array([0.0, *controls[t % EPISODE_STEPS]]))
        return n_steps

    try:
        return timed(run)
    finally:
        sim.close()


def bench_reset(config: ClothConfig, n_resets: int = 200) -> float:
    """Mean wall time of ``ClothSim.reset()`` in ms (rest shape already cached)."""
    with ClothSim(config) as sim:
        start = time.perf_counter()
        for _ in range(n_resets):
            sim.reset()
        return 1e3 * (time.perf_counter() - start) / n_resets


def bench_env(n_steps: int, controls: np.ndarray, seed: int, config: ClothConfig) -> tuple[float, float, int]:
    import gymnasium as gym

    import cloth_gym  # noqa: F401  (registers the envs)

    env = gym.make(ENV_ID, config=config)
    env.reset(seed=seed)

    def run() -> int:
        for t in tqdm(range(n_steps), desc="gym env", leave=False, disable=not show_progress(True)):
            _, _, terminated, truncated, _ = env.step(controls[t % EPISODE_STEPS].astype(np.float32))
            if terminated or truncated:
                env.reset()
        return n_steps

    try:
        return timed(run)
    finally:
        env.close()


def bench_vector(kind: str, n_envs: int, n_steps: int, controls: np.ndarray, seed: int) -> tuple[float, float, int]:
    import gymnasium as gym

    import cloth_gym  # noqa: F401

    vector_class = gym.vector.SyncVectorEnv if kind == "sync" else gym.vector.AsyncVectorEnv
    envs = vector_class([lambda: gym.make(ENV_ID) for _ in range(n_envs)])
    envs.reset(seed=seed)
    n_vector_steps = max(1, n_steps // n_envs)

    def run() -> int:
        for t in tqdm(range(n_vector_steps), desc=f"{kind} x{n_envs}", leave=False, disable=not show_progress(True)):
            action = np.repeat(controls[t % EPISODE_STEPS][None].astype(np.float32), n_envs, axis=0)
            envs.step(action)  # autoreset: truncated envs restart on their next step
        return n_vector_steps * n_envs

    try:
        return timed(run)
    finally:
        envs.close()


def markdown_row(name: str, n_envs: int, result: tuple[float, float, int], raw: tuple[float, float, int],
                 cpu_valid: bool = True) -> str:
    """One table row; ratios are time per control step relative to the raw row."""
    wall, cpu, n = result
    rate = n / wall
    wall_ratio = (wall / n) / (raw[0] / raw[2])
    if cpu_valid and cpu > 0:
        cpu_cells = f"{n / cpu:.0f} | {(cpu / n) / (raw[1] / raw[2]):.2f}×"
    else:
        cpu_cells = "n/a (workers) | n/a"
    return f"| {name} | {n_envs} | {rate:.0f} | {rate / n_envs:.0f} | {wall_ratio:.2f}× | {cpu_cells} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=cli_int(1), default=2000, help="control steps per row (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the oscillation parameters and env resets")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a candidate cloth: override a ClothConfig field (repeatable; one candidate)")
    parser.add_argument("--candidate", action="append", default=[], metavar="'NAME=VALUE ...'",
                        help="another candidate cloth, its overrides separated by spaces (repeatable)")
    parser.add_argument("--repeats", type=cli_int(1), default=3,
                        help="interleaved rounds of the cloth ratio table after a warm-up round (default 3)")
    parser.add_argument("--ratio-steps", type=cli_int(1), default=None,
                        help="control steps per cloth and round of the ratio table (default: --steps)")
    parser.add_argument("--ratios-only", action="store_true", help="print only the cloth ratio table")
    parser.add_argument("--out", default=None, metavar="PATH",
                        help="also write the printed Markdown to PATH (atomically)")
    args = parser.parse_args()
    if args.steps < EPISODE_STEPS:
        raise ValueError(f"--steps must be >= {EPISODE_STEPS}, got {args.steps}")
    ratio_steps = args.steps if args.ratio_steps is None else args.ratio_steps
    cloths = {"raw cloth": ClothConfig(**RAW_CLOTH), "no drag (undamped)": ClothConfig(**UNDAMPED_CLOTH),
              "drag (default)": ClothConfig()}
    specs = ([args.set] if args.set else []) + [spec.split() for spec in args.candidate]
    for i, pairs in enumerate(specs, 1):
        cloths[f"candidate {i}"] = ClothConfig(**field_overrides(ClothConfig, pairs, "--set/--candidate"))
    controls = episode_controls(args.seed, cloths["drag (default)"])
    output = []
    if not args.ratios_only:
        output.append(speed_tables(args.steps, args.seed, controls))
    best = cloth_ratios(cloths, ratio_steps, controls, args.repeats)
    output.append(f"\nRaw PyBullet stepping and ClothSim.step per cloth, CPU time of this process, best of {args.repeats} interleaved "
                  f"rounds of {ratio_steps} control steps after a warm-up round; rate relative to the raw cloth "
                  f"({', '.join(f'{k}={v!r}' for k, v in RAW_CLOTH.items())}) in the same run.\n")
    output.append(ratio_table(cloths, best, ratio_steps))
    text = "\n".join(output)
    print(text)
    if args.out is not None:
        with atomic_open(args.out, "w") as handle:
            handle.write(text.lstrip("\n") + "\n")


def speed_tables(n_steps: int, seed: int, controls: np.ndarray) -> str:
    """The raw / ClothSim / env / vector-env and reset tables (Markdown) of the default and undamped cloth."""
    configs = {"drag (default)": ClothConfig(), "no drag": ClothConfig(**UNDAMPED_CLOTH)}
    rows, resets, notes = [], {}, []
    try:
        import cloth_gym  # noqa: F401
    except ImportError as error:
        notes.append(f"Gymnasium rows skipped: `import cloth_gym` failed ({error}).")
        cloth_gym = None
    for label, config in configs.items():
        raw = bench_raw(n_steps, controls, config)
        rows += [markdown_row(f"{label}: raw PyBullet (substeps + anchors + getMeshData)", 1, raw, raw),
                 markdown_row(f"{label}: ClothSim.step (+ reset every 100)", 1,
                              bench_sim(n_steps, controls, config), raw)]
        if cloth_gym is not None:
            rows.append(markdown_row(f'{label}: gym.make("{ENV_ID}")', 1,
                                     bench_env(n_steps, controls, seed, config), raw))
            if label == "drag (default)":
                for kind in ("sync", "async"):
                    for n_envs in (2, 4):
                        result = bench_vector(kind, n_envs, n_steps, controls, seed)
                        name = "SyncVectorEnv" if kind == "sync" else "AsyncVectorEnv"
                        rows.append(markdown_row(f"{label}: {name}", n_envs, result, raw, cpu_valid=kind == "sync"))
        resets[label] = bench_reset(config)

    default = configs["drag (default)"]
    lines = [f"\nPhysics {default.physics_hz:g} Hz, control {default.control_hz:g} Hz ({default.substeps} substeps), "
             f"{default.n_nodes} nodes, {len(default.drag_node_indices)} drag proxies; {n_steps} control steps "
             f"per row.\n",
             "| mode | envs | steps/s total (wall) | steps/s per env (wall) | time/step vs raw (wall) "
             "| steps/s (CPU time) | time/step vs raw (CPU) |",
             "|---|---|---|---|---|---|---|",
             *rows,
             "\n| cloth | ClothSim.reset() (ms, mean of 200) |\n|---|---|",
             *(f"| {label} | {ms:.1f} |" for label, ms in resets.items()),
             *(f"\n{note}" for note in notes)]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
