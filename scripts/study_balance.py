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
Markdown table.
"""

from __future__ import annotations

import argparse
import csv
import functools
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from cgpdm import CGPDM, PCALinear, mean_node_distance
from cgpdm.benchmarks import benchmark_sequences, open_loop_error
from cloth_gym import cli
from cloth_gym.data import collect_dataset
from cloth_gym.utils import atomic_open, show_progress

STRUCTURES = ("advanced", "naive")
LATENTS = {"auto": "auto", "joint": True, "fixed": False}  # --latents label -> fit(optimise_latents=...)


@dataclass(frozen=True)
class Config:
    """One point of the sweep: structure, λ label, noise-floor label and latents label."""

    structure: str
    balance: str
    floor: str
    latents: str

    @property
    def label(self) -> str:
        return f"λ = {self.balance}, r = {self.floor}, {self.latents} X"


@dataclass
class Run:
    """One fit: its configuration, seed, and the error curve along the iterations."""

    config: Config
    seed: int
    iterations: list[int] = field(default_factory=list)
    losses: list[float] = field(default_factory=list)
    test_errors: list[float] = field(default_factory=list)
    validation: dict[int, float] = field(default_factory=dict)
    early_stopped_error: float = math.nan
    early_stop_iteration: int = 0
    fit_seconds: float = math.nan

    @property
    def final_error(self) -> float:
        return self.test_errors[-1]

    @property
    def best(self) -> tuple[float, int]:
        i = int(np.argmin(self.test_errors))
        return self.test_errors[i], self.iterations[i]


MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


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
    return cli.parse(parser, argv)


def floor_label(text: str) -> str:
    """Validate one --floors value ('none', 'auto' or a number ≥ 0) and return it as given."""
    if text not in ("none", "auto"):
        try:
            valid = float(text) >= 0 and math.isfinite(float(text))
        except ValueError:
            valid = False
        if not valid:
            raise argparse.ArgumentTypeError(f"--floors expects 'none', 'auto' or a number ≥ 0, got {text!r}")
    return text


def floor_value(label: str) -> float | str | None:
    """--floors label -> CGPDM(dynamics_noise_floor=...)."""
    return None if label == "none" else "auto" if label == "auto" else float(label)


def balance_value(label: str, D: int, d: int) -> float | str:
    """'auto' stays symbolic (the model resolves it with its active D); 'sqrt' = √(D/d); else a float."""
    if label == "auto":
        return "auto"
    if label == "sqrt":
        return math.sqrt(D / d)
    return float(label)


def run_one(config: Config, seed: int, train, val, test, args: argparse.Namespace) -> Run:
    (Ys, Us), (Ys_val, Us_val), (U_test, Y_test) = train, val, test
    run = Run(config, seed)

    def callback(iteration: int, model: CGPDM) -> None:
        if iteration % args.eval_every == 0:
            run.iterations.append(iteration)
            run.losses.append(model.loss_history[-1])
            run.test_errors.append(batched_error(model, U_test, Y_test))

    balance = balance_value(config.balance, Ys[0].shape[1], args.latent_dim)
    model = CGPDM(args.latent_dim, config.structure, balance=balance, dynamics_noise_floor=floor_value(config.floor),
                  seed=seed)
    start = time.perf_counter()
    model.fit(Ys, Us, max_iter=args.max_iter, validation=(Ys_val, Us_val), validation_every=args.val_every,
              callback=callback, progress=False, optimise_latents=LATENTS[config.latents])
    run.fit_seconds = time.perf_counter() - start
    if not run.iterations or run.iterations[-1] != len(model.loss_history) - 1:  # stopped by tol between evals
        run.iterations.append(len(model.loss_history) - 1)
        run.losses.append(model.loss_history[-1])
        run.test_errors.append(run.test_errors[-1] if run.test_errors else math.nan)
    run.validation = dict(model.validation_history)
    run.early_stopped_error = batched_error(model, U_test, Y_test)
    run.early_stop_iteration = min(run.validation, key=run.validation.get) if run.validation else 0
    return run


def batched_error(model: CGPDM, U: np.ndarray, Y_true: np.ndarray) -> float:
    """Mean node distance [m] of one batched open-loop rollout U [B, T, E] against Y_true [B, T+1, D]."""
    _, Y_hat = model.rollout(U)
    return mean_node_distance(Y_true, Y_hat)


def split(args: argparse.Namespace, seed: int, pool):
    """Training and validation sets for ``seed``: disjoint random draws from the pool."""
    Ys, Us, _ = pool
    order = np.random.default_rng(seed).permutation(len(Ys))
    train_idx, val_idx = order[: args.n_train], order[args.n_train: args.n_train + args.n_val]
    return ([Ys[i] for i in train_idx], [Us[i] for i in train_idx]), \
        ([Ys[i] for i in val_idx], [Us[i] for i in val_idx])


def mean_std(values: list[float], fmt: str = "{:.4f}") -> str:
    return f"{fmt.format(np.mean(values))} ± {fmt.format(np.std(values))}"


def configurations(args: argparse.Namespace) -> list[Config]:
    """Every structure × λ × floor × latents combination, in table order."""
    return [Config(structure, balance, floor, latents) for structure in args.structures for balance in args.balances
            for floor in args.floors for latents in args.latents]


def markdown_table(runs: list[Run], baseline: dict[int, float], source: str, args: argparse.Namespace) -> str:
    lines = [
        f"Open-loop test error (mean node distance, m; mean ± std over {args.seeds} training sets of "
        f"{args.n_train} sequences; {args.n_test} test sequences; {source}; max_iter = {args.max_iter}, "
        f"validation on {args.n_val} extra sequences every {args.val_every} iterations)",
        "",
        "| structure | λ | noise floor r | latents | final error | best error (oracle) | iteration of best | "
        "early-stopped error | early-stop iteration | fit time [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for config in configurations(args):
        group = [r for r in runs if r.config == config]
        if not group:
            continue
        lines.append(
            f"| {config.structure} | {config.balance} | {config.floor} | {config.latents} | "
            f"{mean_std([r.final_error for r in group])} | "
            f"{mean_std([r.best[0] for r in group])} | {np.mean([r.best[1] for r in group]):.0f} | "
            f"{mean_std([r.early_stopped_error for r in group])} | "
            f"{np.mean([r.early_stop_iteration for r in group]):.0f} | {np.mean([r.fit_seconds for r in group]):.1f} |"
        )
    lines.append(f"| PCA + linear baseline | — | — | — | {mean_std(list(baseline.values()))} | — | — | — | — | — |")
    return "\n".join(lines)


def write_csv(runs: list[Run], path: Path) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["structure", "balance", "noise_floor", "latents", "seed", "iteration", "loss", "test_error_m",
                     "validation_error_m"])
    for r in runs:
        c = r.config
        for it, loss, err in zip(r.iterations, r.losses, r.test_errors):
            writer.writerow([c.structure, c.balance, c.floor, c.latents, r.seed, it, f"{loss:.10g}", f"{err:.6g}",
                             f"{r.validation[it]:.6g}" if it in r.validation else ""])
    with atomic_open(path, "w") as handle:
        handle.write(buffer.getvalue())


def plot(runs: list[Run], baseline: dict[int, float], source: str, args: argparse.Namespace, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(args.structures), figsize=(6 * len(args.structures), 4.2), squeeze=False,
                             sharey=True)
    for ax, structure in zip(axes[0], args.structures):
        for config in configurations(args):
            group = [r for r in runs if r.config == config and config.structure == structure]
            if not group:
                continue
            length = min(len(r.test_errors) for r in group)
            its = np.array(group[0].iterations[:length])
            curves = np.array([r.test_errors[:length] for r in group])
            (line,) = ax.plot(its, curves.mean(0), label=config.label)
            ax.fill_between(its, curves.min(0), curves.max(0), color=line.get_color(), alpha=0.2)
            stops = [(r.early_stop_iteration, r.early_stopped_error) for r in group]
            ax.scatter(*zip(*stops), color=line.get_color(), marker="v", s=25, zorder=3)
        ax.axhline(np.mean(list(baseline.values())), color="k", ls="--", lw=1, label="PCA + linear")
        ax.set(title=f"{structure} CGPDM", xlabel="L-BFGS iteration", yscale="log")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("open-loop test error [m]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{source}: mean (line), min–max over {args.seeds} training sets (band), early stop (▼)", fontsize=9)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    with atomic_open(path, "wb") as handle:
        handle.write(buffer.getvalue())


def load_sequences(args: argparse.Namespace):
    """(pool, test) sequence triples (Ys, Us, Ys_clean), generated with fixed seeds 1 and 2."""
    meta = np.array([int(args.cloth), args.pool, args.n_test])
    if args.data_cache is not None and args.data_cache.exists():
        with np.load(args.data_cache) as npz:
            if not np.array_equal(npz["meta"], meta):
                raise ValueError(f"--data-cache {args.data_cache} holds (cloth, pool, n_test) = {npz['meta'].tolist()}, "
                                 f"not {meta.tolist()}")
            return tuple(tuple(list(npz[f"{part}_{key}"]) for key in ("Y", "U", "Y_clean")) for part in ("pool", "test"))
    simulator = functools.partial(collect_dataset, 90.0) if args.cloth else None  # PyBullet cloth, R = 90°
    parts = (benchmark_sequences(args.pool, seed=1, simulator=simulator),
             benchmark_sequences(args.n_test, seed=2, simulator=simulator))
    if args.data_cache is not None:
        arrays = {f"{part}_{key}": np.stack(seqs) for part, triple in zip(("pool", "test"), parts)
                  for key, seqs in zip(("Y", "U", "Y_clean"), triple)}
        with atomic_open(args.data_cache, "wb") as handle:
            np.savez(handle, meta=meta, **arrays)
    return parts


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    source = "PyBullet cloth, R = 90°" if args.cloth else "lifted pendulum (D = 192)"
    pool, (_, U_test_list, Y_test_list) = load_sequences(args)
    T = len(Y_test_list[0]) - 1
    test = (np.stack([u[:T] for u in U_test_list]), np.stack(Y_test_list))
    runs, baseline = [], {}
    jobs = [(config, seed) for seed in range(args.seeds) for config in configurations(args)]
    for config, seed in tqdm(jobs, desc="balance study", unit="fit", disable=not show_progress(True)):
        train, val = split(args, seed, pool)
        if seed not in baseline:
            base = PCALinear(args.latent_dim).fit(*train)
            baseline[seed] = open_loop_error(base.predict, list(test[1]), list(test[0]), mean_node_distance)
        runs.append(run_one(config, seed, train, val, test, args))
    print(markdown_table(runs, baseline, source, args))
    args.out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(runs, args.out_dir / f"{args.stem}.csv")
    plot(runs, baseline, source, args, args.out_dir / f"{args.stem}.png")
    print(f"\nwrote {args.out_dir / (args.stem + '.csv')} and {args.out_dir / (args.stem + '.png')}")


if __name__ == "__main__":
    main()
