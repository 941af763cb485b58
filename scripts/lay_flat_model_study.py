"""Which cloth model predicts the cloth laid on the table? Open-loop errors on held-out lay-flat episodes.

Fits each candidate model (kind, frame, latent dimension) on scripted true episodes of
``cloth_gym/ClothLayFlat-v0`` and reports its open-loop error on held-out ones, over the episode and
at the last step (logic: :mod:`agents.studies.lay_flat_model`).

    OMP_NUM_THREADS=1 python scripts/lay_flat_model_study.py --out-dir docs
    OMP_NUM_THREADS=1 python scripts/lay_flat_model_study.py --train-episodes 4 --test-episodes 2 --max-iter 10

Writes ``lay_flat_model.md`` (with this command in it) and ``.csv`` under ``--out-dir`` and prints the table.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from agents.studies.lay_flat_model import LayFlatModelConfig, report, run, write
from cloth_gym import LayFlatTask, cli
from cloth_gym.utils import field_overrides

REPO_ROOT = Path(__file__).resolve().parent.parent
MAX_COUNT = 10**6


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--train-episodes", type=cli.integer(1, MAX_COUNT), default=24, help="true episodes fitted on")
    parser.add_argument("--test-episodes", type=cli.integer(1, MAX_COUNT), default=10, help="held-out true episodes")
    parser.add_argument("--action-noise", type=cli.real(0.0, 0.1), default=0.01, help="exploration noise std, m per step")
    parser.add_argument("--max-iter", type=cli.integer(1, MAX_COUNT), default=150, help="L-BFGS iterations per fit")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="base seed of every random choice")
    parser.add_argument("--task", action="append", default=[], metavar="NAME=VALUE",
                        help="LayFlatTask field override (repeatable), e.g. deadline_steps=40")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "lay_flat_model")
    args = parser.parse_args(argv)
    with cli.checking(parser), cli.about("--task"):
        task = LayFlatTask(**field_overrides(LayFlatTask, args.task, "--task"))
    args.config = LayFlatModelConfig(train_episodes=args.train_episodes, test_episodes=args.test_episodes,
                                     action_noise=args.action_noise, max_iter=args.max_iter, seed=args.seed, task=task)
    return args


def main(argv: list[str] | None = None) -> list[Path]:
    args = parse_args(argv)
    words = sys.argv[1:] if argv is None else argv
    command = ("OMP_NUM_THREADS=1 python scripts/lay_flat_model_study.py " + " ".join(shlex.quote(w) for w in words)).strip()
    result = run(args.config, progress=lambda text: print(text, flush=True))
    print("\n" + report(result, command))
    return write(result, args.out_dir, command)


if __name__ == "__main__":
    main()
