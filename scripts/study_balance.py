r"""Evidence for the CGPDM fit defaults: open-loop error on held-out control sequences vs. L-BFGS
iterations, for the objective balance λ in L_y + λ·L_x (λ = 1: the paper; "auto": λ = D/d),
the dynamics noise floor r (``CGPDM(dynamics_noise_floor=...)``), joint vs. fixed (PCA) latents
(``fit(optimise_latents=...)``) and validation early stopping, both structures, several training sets.
One loop runs every configuration structure × λ × floor × latents × training set.

Each run fits on ``--n-train`` sequences drawn (per seed) from a pool, with ``--n-val`` other pool
sequences as the validation set of ``fit(validation=...)`` (checked every ``--val-every``
iterations, best parameters kept), and scores open-loop predictions from ``model.x0`` on
``--n-test`` fixed test sequences (mean node distance, m) every ``--eval-every`` iterations via the
fit callback. One fit therefore gives the final-iteration error, the best error along the way
(an oracle) and the early-stopped error (the model ``fit`` returns).

    python scripts/study_balance.py            # lifted pendulum "cloth" (D = 192), ~10 min on 1 core
    python scripts/study_balance.py --cloth    # PyBullet cloth, R = 90° (collects ~40 trajectories first)

Evidence for the ``dynamics_noise_floor="auto"`` (naive r = 0.3, advanced none) and
``fit(optimise_latents="auto")`` (naive fixed, advanced joint) defaults (~10 min on 1 core,
data collected on the first run, then reused):

    OMP_NUM_THREADS=1 python scripts/study_balance.py --cloth --data-cache /tmp/study/cloth_data.npz \
        --seeds 2 --max-iter 150 --balances auto --floors none 0.3 1.0 --latents joint fixed \
        --stem defaults_study

(cloth half; without ``--cloth --data-cache ...`` and with ``--out-dir /tmp`` it gives the lifted-pendulum
half, ~7 min. The D = 60 pendulum numbers in the ``fit`` docstring come from the tests' learning protocol.)

Writes <out-dir>/<stem>.png and .csv (default docs/balance_study.*, atomically) and prints a
Markdown table. The study is :mod:`agents.studies.balance` (``run_balance``/``report_balance``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.studies.balance import (
    LATENTS,
    STRUCTURES,
    BalanceConfig,
    check_floor_label,
    report_balance,
    run_balance,
    write_balance,
)
from cloth_gym import cli

MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def floor_label(text: str) -> str:
    """Validate one --floors value ('none', 'auto' or a number ≥ 0) and return it as given."""
    try:
        return check_floor_label(text, "--floors")
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cloth", action="store_true", help="use PyBullet cloth data (R = 90°) instead of the lifted pendulum")
    parser.add_argument("--seeds", type=cli.integer(1, MAX_COUNT), default=3, help="training sets (seeds 0..n-1)")
    parser.add_argument("--n-train", type=cli.integer(1, MAX_COUNT), default=10)
    parser.add_argument("--n-val", type=cli.integer(1, MAX_COUNT), default=2)
    parser.add_argument("--n-test", type=cli.integer(1, MAX_COUNT), default=10)
    parser.add_argument("--pool", type=cli.integer(1, MAX_COUNT), default=30, help="sequences the training/validation sets are drawn from")
    parser.add_argument("--max-iter", type=cli.integer(0, MAX_COUNT), default=300)
    parser.add_argument("--eval-every", type=cli.integer(1, MAX_COUNT), default=10)
    parser.add_argument("--val-every", type=cli.integer(1, MAX_COUNT), default=10)
    parser.add_argument("--balances", nargs="+", default=["1", "sqrt", "auto"],
                        help="λ values: numbers, 'sqrt' (√(D/d)) or 'auto' (D/d)")
    parser.add_argument("--floors", nargs="+", default=["auto"], type=floor_label,
                        help="dynamics_noise_floor values: 'none', 'auto' or non-negative numbers")
    parser.add_argument("--latents", nargs="+", default=["auto"], choices=list(LATENTS),
                        help="fit(optimise_latents=...): joint (True), fixed (False) or auto")
    parser.add_argument("--structures", nargs="+", default=list(STRUCTURES), choices=STRUCTURES)
    parser.add_argument("--latent-dim", type=cli.integer(1, MAX_COUNT), default=3)
    parser.add_argument("--threads", type=cli.integer(1, MAX_COUNT), default=1, help="torch threads")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=Path(__file__).resolve().parents[1] / "docs")
    parser.add_argument("--stem", default="balance_study", help="output file stem in --out-dir")
    parser.add_argument("--data-cache", type=cli.output_file(), help="reuse (or create) this .npz of pool and test sequences")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    config = BalanceConfig(
        cloth=args.cloth, seeds=args.seeds, n_train=args.n_train, n_val=args.n_val, n_test=args.n_test, pool=args.pool,
        max_iter=args.max_iter, eval_every=args.eval_every, val_every=args.val_every, balances=tuple(args.balances),
        floors=tuple(args.floors), latents=tuple(args.latents), structures=tuple(args.structures),
        latent_dim=args.latent_dim, threads=args.threads, data_cache=args.data_cache)
    result = run_balance(config)
    print(report_balance(result))
    csv_path, png_path = write_balance(result, args.out_dir, args.stem)
    print(f"\nwrote {csv_path} and {png_path}")


if __name__ == "__main__":
    main()
