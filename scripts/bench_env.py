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

"time/step vs raw" is the time per control step relative to the raw row of the same cloth (the
overhead ratio). Each round every row runs ``--steps`` control steps, the rows taking turns every
``CHUNK_STEPS`` steps, and each row keeps its best of ``--repeats`` rounds after a warm-up round,
so a machine whose speed drifts moves all rows together. Wall-clock rates depend on what else runs on the machine; the CPU-time
column (this process only, so not for AsyncVectorEnv) is less sensitive to that.

A second table compares cloths by the CPU time of raw PyBullet stepping (the cost of the cloth
itself), each as a rate ratio to the raw cloth without drag or spring damping
(``air_drag=0, damping_stiffness=0``) in the same process: the undamped cloth, the default and
any candidates (``--set``, ``--candidate``), interleaved in the same way (``--ratio-steps`` per
round, resets not timed), best of ``--repeats`` rounds per cloth; both raw stepping and ``ClothSim.step`` (only the latter
moves the proxies of ``drag_nodes="alternating"``, so compare that column for it). ``--ratios-only`` prints only that table.

    OMP_NUM_THREADS=1 python scripts/bench_env.py --out docs/bench_env.md   # both tables, defaults
    OMP_NUM_THREADS=1 python scripts/bench_env.py --ratios-only --set drag_nodes=all --set damping_stiffness=0
    OMP_NUM_THREADS=1 python scripts/bench_env.py --ratios-only --out docs/cloth_speed.md \
        --candidate "drag_nodes=all damping_stiffness=0" --candidate "damping_stiffness=0"
"""

from __future__ import annotations

import argparse

from agents.studies.env_benchmark import (
    CHUNK_STEPS,
    EPISODE_STEPS,
    EnvBenchmarkConfig,
    base_cloths,
    report_env_benchmark,
    run_env_benchmark,
)
from cloth_gym import cli
from cloth_gym.sim import ClothConfig
from cloth_gym.utils import atomic_open, field_overrides


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=cli.integer(EPISODE_STEPS, 10**7), default=400,
                        help="control steps per row and round of the speed table (default 400)")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="seed of the oscillation parameters and env resets")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a candidate cloth: override a ClothConfig field (repeatable; one candidate)")
    parser.add_argument("--candidate", action="append", default=[], metavar="'NAME=VALUE ...'",
                        help="another candidate cloth, its overrides separated by spaces (repeatable)")
    parser.add_argument("--repeats", type=cli.integer(1, 1000), default=3,
                        help="interleaved rounds of each table after a warm-up round (default 3)")
    parser.add_argument("--ratio-steps", type=cli.integer(CHUNK_STEPS, 10**7), default=None,
                        help="control steps per cloth and round of the ratio table (default: --steps)")
    parser.add_argument("--ratios-only", action="store_true", help="print only the cloth ratio table")
    parser.add_argument("--out", type=cli.output_file(), default=None, metavar="PATH",
                        help="also write the printed Markdown to PATH (atomically)")
    args = parser.parse_args(argv)
    with cli.checking(parser):  # before any work
        args.ratio_steps = args.steps if args.ratio_steps is None else args.ratio_steps
        for flag, value in (("--steps", args.steps), ("--ratio-steps", args.ratio_steps)):
            if value % CHUNK_STEPS:
                raise cli.FlagError(flag, f"must be a multiple of {CHUNK_STEPS} (the rows take turns every "
                                          f"{CHUNK_STEPS} steps), got {value}")
        args.cloths = bench_cloths(args.set, args.candidate)
    return args


def bench_cloths(set_pairs: list[str], candidates: list[str]) -> dict[str, ClothConfig]:
    """The ratio table's cloths: the raw, undamped and default cloth, then the candidates of ``--set``
    (one) and ``--candidate`` (one each, overrides separated by spaces)."""
    cloths = base_cloths()
    specs = [("--set", set_pairs)] if set_pairs else []
    specs += [("--candidate", spec.split()) for spec in candidates]
    for i, (flag, pairs) in enumerate(specs, 1):
        with cli.about(flag):
            cloths[f"candidate {i}"] = ClothConfig(**field_overrides(ClothConfig, pairs, flag))
    return cloths


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    config = EnvBenchmarkConfig(steps=args.steps, seed=args.seed, repeats=args.repeats, ratio_steps=args.ratio_steps,
                                cloths=args.cloths, ratios_only=args.ratios_only)
    text = report_env_benchmark(run_env_benchmark(config))
    print(text)
    if args.out is not None:
        with atomic_open(args.out, "w") as handle:
            handle.write(text.lstrip("\n") + "\n")


if __name__ == "__main__":
    main()
