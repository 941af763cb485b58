"""The model-based loop (policy route, keep-best) on several seeds: the deployed success per iteration.

See :mod:`agents.studies.loop`.

    OMP_NUM_THREADS=1 python scripts/loop_study.py --seeds 0 1 2 --workers 2 --docs
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.paper.executors import BACKENDS
from agents.studies.loop import LoopStudyConfig, report_loop_study, run_loop_study
from cloth_gym import cli
from cloth_gym.utils import atomic_open

REPO_ROOT = Path(__file__).resolve().parent.parent


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=cli.seed(), nargs="+", default=[0, 1, 2], help="loop seeds")
    parser.add_argument("--iterations", type=cli.integer(1, 100), default=3, help="loop iterations per seed")
    parser.add_argument("--eval-goals", type=cli.integer(1, 10_000), default=20, help="the loop's evaluation goals")
    parser.add_argument("--workers", type=cli.integer(1, 64), default=1, help="processes (one seed each)")
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="where the seeds run: local processes or Ray tasks (RAY_ADDRESS: an existing cluster)")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "loop_study")
    parser.add_argument("--docs", action="store_true", help="also write docs/loop_study.md")
    args = parser.parse_args(argv)
    with cli.checking(parser):
        if len(set(args.seeds)) != len(args.seeds):
            raise cli.FlagError("--seeds", f"each seed at most once, got {args.seeds}")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    config = LoopStudyConfig(seeds=tuple(args.seeds), loop={"iterations": args.iterations,
                                                             "eval_goals": args.eval_goals},
                             workers=args.workers, backend=args.backend, out_dir=args.out_dir)
    text = report_loop_study(run_loop_study(config))
    print(text)
    for folder in [args.out_dir] + ([REPO_ROOT / "docs"] if args.docs else []):
        with atomic_open(folder / "loop_study.md", "w") as handle:
            handle.write(text)


if __name__ == "__main__":
    main()
