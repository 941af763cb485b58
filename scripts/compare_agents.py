"""Model-based vs model-free on the deadline transport, judged on the true sim.

The study is :mod:`agents.studies.compare_agents` (the curves, the final table's agents and the stages'
files are described there): ``run_compare_agents``/``report_compare_agents``.

    OMP_NUM_THREADS=1 python scripts/compare_agents.py --goals 50
    # or in stages: --stage mbrl & --stage sac in two processes, then --stage table

Writes ``learning_curves.png``, ``compare_agents.md``/``.csv``, ``curves.json`` (with ``--docs`` also into
docs/, beside the loop's log as docs/mbrl_log.json) and the SAC agent's policy (``sac_true_sim.pt``)
under ``--out-dir``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from agents.loop.evaluation import HELD_OUT_SEED_OFFSET, write_tables
from agents.studies.compare_agents import CompareAgentsConfig, report_compare_agents, run_compare_agents
from cloth_gym import cli
from cloth_gym.utils import atomic_open

REPO_ROOT = Path(__file__).resolve().parent.parent
MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--goals", type=cli.integer(1, MAX_COUNT), default=50, help="seeded goals of the final table")
    parser.add_argument("--curve-goals", type=cli.integer(1, MAX_COUNT), default=10, help="goals per learning-curve point")
    parser.add_argument("--iterations", type=cli.integer(1, MAX_COUNT), default=2, help="model-based loop iterations")
    parser.add_argument("--initial-episodes", type=cli.integer(1, MAX_COUNT), default=6)
    parser.add_argument("--sac-steps", type=cli.integer(1, MAX_COUNT), default=2_000, help="true-sim steps of model-free SAC")
    parser.add_argument("--sac-eval-every", type=cli.integer(1, MAX_COUNT), default=500)
    parser.add_argument("--sac-batch-size", type=cli.integer(1, MAX_COUNT), default=None, help="SAC minibatch (default: agents.control.sb3's 512)")
    parser.add_argument("--sac-train-freq", type=cli.integer(1, MAX_COUNT), default=1,
                        help="true-sim steps per SAC gradient step (1: one update per step)")
    parser.add_argument("--ppo-steps", type=cli.integer(1, MAX_COUNT), default=200_000, help="surrogate steps of PPO")
    parser.add_argument("--n-samples", type=cli.integer(1, MAX_COUNT), default=64, help="CEM samples of the MPC agent")
    parser.add_argument("--seed", type=cli.seed(HELD_OUT_SEED_OFFSET), default=0)
    parser.add_argument("--stage", choices=("all", "mbrl", "sac", "table"), default="all",
                        help="run one stage (each is saved under --out-dir; 'mbrl' and 'sac' can run in parallel "
                             "processes, 'table' then reuses both)")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "compare_agents")
    parser.add_argument("--docs", action="store_true",
                        help="the table stage also writes docs/compare_agents.md/.csv, docs/curves.json and "
                             "docs/mbrl_log.json (the loop's log)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    config = CompareAgentsConfig(
        goals=args.goals, curve_goals=args.curve_goals, iterations=args.iterations,
        initial_episodes=args.initial_episodes, sac_steps=args.sac_steps, sac_eval_every=args.sac_eval_every,
        sac_batch_size=args.sac_batch_size, sac_train_freq=args.sac_train_freq, ppo_steps=args.ppo_steps,
        n_samples=args.n_samples, seed=args.seed, out_dir=args.out_dir)
    out = args.out_dir
    start = time.perf_counter()
    result = run_compare_agents(config, args.stage)
    if result is None:  # the mbrl or sac stage alone
        return []
    print("\n" + report_compare_agents(result))
    write_tables(result.rows, result.task, out / "compare_agents")
    if args.docs:
        docs = REPO_ROOT / "docs"
        write_tables(result.rows, result.task, docs / "compare_agents")
        with atomic_open(docs / "curves.json", "w") as fh:
            json.dump(result.curves, fh, indent=1)
        with atomic_open(docs / "mbrl_log.json", "w") as fh:  # the loop's own export (config + log), as written
            fh.write((out / "mbrl" / "log.json").read_text())
    print(f"total {time.perf_counter() - start:.0f} s; wrote {out}")
    return result.rows


if __name__ == "__main__":
    main()
