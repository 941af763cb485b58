"""MPC in real time: planner × samples × iterations × horizon / warm start -> ms per control step -> success.

The study is :mod:`agents.studies.mpc_benchmark` (rows, timings and metrics are described there):
``run_mpc_benchmark``/``report_mpc_benchmark``. The model: ``model.pt`` written by
``python scripts/mbrl.py`` (the model-based loop's last fit), e.g.::

    python scripts/mbrl.py --iterations 5 --n-samples 96 --out-dir runs/mbrl_bench
    python scripts/bench_mpc.py --model runs/mbrl_bench/model.pt --goals 50 --docs

``--docs`` writes the tables to docs/bench_mpc.md and the rows to docs/bench_mpc.csv (with
``--out-stem STEM``: STEM.md / STEM.csv instead). ``--policy FILE`` adds a row for a saved
:class:`agents.LatentPolicy` acting on the same model (no planning: the "plan" time is its MLP
call), timed the same way.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.studies.mpc_benchmark import (
    DEFAULT_MODEL_NOTE,
    REFERENCES,
    SETTINGS,
    MPCBenchmarkConfig,
    report_mpc_benchmark,
    run_mpc_benchmark,
    unknown_settings,
    write_mpc_benchmark,
)
from cloth_gym import cli

DOCS = Path(__file__).resolve().parents[1] / "docs"
MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=cli.input_file(), required=True, help="a ClothModel file (model.pt of scripts/mbrl.py)")
    parser.add_argument("--goals", type=cli.integer(1, MAX_COUNT), default=50, help="seeded goals per row for the success rate")
    parser.add_argument("--reference-goals", type=cli.integer(1, MAX_COUNT), default=10,
                        help=f"goals of the slow reference rows {list(REFERENCES)}")
    parser.add_argument("--timing-episodes", type=cli.integer(1, MAX_COUNT), default=2, help="episodes per timing round")
    parser.add_argument("--rounds", type=cli.integer(1, MAX_COUNT), default=3, help="interleaved timing rounds (best kept)")
    parser.add_argument("--filter-episodes", type=cli.integer(0, MAX_COUNT), default=5, help="episodes of the filter table (0: skip)")
    parser.add_argument("--settings", default=None,
                        help=f"semicolon-separated subset of: {'; '.join(SETTINGS)} (default: all)")
    parser.add_argument("--model-note", default=DEFAULT_MODEL_NOTE,
                        help="how the model was made (printed with the table)")
    parser.add_argument("--seed", type=cli.seed(), default=0)
    parser.add_argument("--docs", action="store_true", help="write docs/bench_mpc.md and docs/bench_mpc.csv")
    parser.add_argument("--out-stem", type=cli.output_file(), default=None, help="write STEM.md / STEM.csv (instead of docs/)")
    parser.add_argument("--policy", type=cli.input_file(), default=None, help="a LatentPolicy file acting on --model: one more row")
    args = parser.parse_args(argv)
    settings = None if args.settings is None else tuple(n.strip() for n in args.settings.split(";"))
    unknown = unknown_settings(settings or ())
    if unknown:
        parser.error(f"unknown settings {unknown}; known: {list(SETTINGS)}")
    config = MPCBenchmarkConfig(
        model=args.model, goals=args.goals, reference_goals=args.reference_goals,
        timing_episodes=args.timing_episodes, rounds=args.rounds, filter_episodes=args.filter_episodes,
        settings=settings, model_note=args.model_note, seed=args.seed, policy=args.policy)
    result = run_mpc_benchmark(config)
    command = f"python scripts/bench_mpc.py {' '.join(sys.argv[1:])}"
    print(report_mpc_benchmark(result, command))
    stem = args.out_stem if args.out_stem is not None else (DOCS / "bench_mpc" if args.docs else None)
    if stem is not None:
        write_mpc_benchmark(result, stem, command)


if __name__ == "__main__":
    main()
