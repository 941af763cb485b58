"""Quickstart: the project's whole pipeline at small scale (a few minutes on 2 cores).

The pipeline is :mod:`agents.studies.quickstart` (its steps are described there): a small oscillation
dataset of the PyBullet cloth, a strip of true cloth frames, a CGPDM fitted and scored open loop, and the
agent (the checked recipe ``agents.run_recipe``, or PPO in the surrogate) judged on the TRUE simulator
beside the scripted min-jerk move and a random policy. A failed self-check makes the script exit with
status 1 (after writing everything).

    python scripts/quickstart.py                  # writes under outputs/quickstart/
    python scripts/quickstart.py --agent ppo      # PPO in the batched surrogate instead (--agent-steps)
    python scripts/quickstart.py --agent-steps 0  # steps 1-3 only (about 30 s)
    python scripts/quickstart.py --docs           # also refreshes docs/cloth_frames.png and docs/quickstart_output.md

Every table it prints is also written to ``<out-dir>/summary.md`` (``--docs``: copied to
docs/quickstart_output.md, which the README includes; tests/test_docs.py checks it against a rerun).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.common.seeding import HELD_OUT_SEED_OFFSET
from agents.studies.quickstart import QuickstartConfig, report_quickstart, run_quickstart
from cloth_gym import cli
from cloth_gym.utils import atomic_open

REPO_ROOT = Path(__file__).resolve().parent.parent


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "quickstart", help="output folder")
    parser.add_argument("--seed", type=cli.seed(HELD_OUT_SEED_OFFSET), default=0, help="base seed of every random choice")
    parser.add_argument("--workers", type=cli.integer(1, 1024), default=None, help="processes for data collection (default: all CPUs)")
    parser.add_argument("--docs", action="store_true",
                        help="also write docs/cloth_frames.png and docs/quickstart_output.md (the README's block)")
    parser.add_argument("--agent", choices=("latent", "ppo"), default="latent",
                        help="latent: a LatentPolicy trained through the model (default); ppo: PPO in the surrogate")
    parser.add_argument("--agent-steps", type=cli.integer(0, 10**9), default=300_000,
                        help="PPO steps in the surrogate with --agent ppo (0 skips the agent part; default 300000)")
    parser.add_argument("--goals", type=cli.integer(1, 100_000), default=20, help="seeded true-sim evaluation goals (default 20)")
    return parser.parse_args(argv)


def write_summary(text: str, path: Path) -> Path:
    """The summary (:func:`agents.studies.quickstart.report_quickstart`) as one markdown file (atomic)."""
    with atomic_open(path, "w") as handle:
        handle.write(text)
    return path


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    docs = REPO_ROOT / "docs"
    config = QuickstartConfig(out_dir=args.out_dir, seed=args.seed, workers=args.workers, agent=args.agent,
                              agent_steps=args.agent_steps, goals=args.goals,
                              frames_copy=docs / "cloth_frames.png" if args.docs else None)
    result = run_quickstart(config)
    summary = report_quickstart(result)
    written = [*result.written, write_summary(summary, args.out_dir / "summary.md")]
    if args.docs:
        written.append(write_summary(summary, docs / "quickstart_output.md"))
    print("\nWrote:\n" + "\n".join(f"  {path}" for path in written))
    if result.status == "failed":
        sys.exit("quickstart: the agent's self-check FAILED (see 'Self-check:' above): this run's policy is not to "
                 "be trusted; try another --seed")


if __name__ == "__main__":
    main()
