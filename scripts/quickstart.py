"""Quickstart: the project's whole pipeline at small scale (a few minutes on 2 cores).

It
1. collects a small oscillation dataset with the PyBullet cloth (2 ranges × 8 trajectories
   × 100 steps at 20 Hz) and saves it as .npz files and in the authors' CSV layout;
2. saves a PNG strip of true cloth frames from one oscillation;
3. fits an advanced CGPDM (d = 3) on 6 trajectories of the R = 30° range, predicts the
   2 held-out trajectories open loop from their control sequences alone, prints the
   paper's error (mean node distance, m) and saves the model and a true-vs-predicted strip;
4. the agent: collects 16 true episodes of the deadline-transport task (320 real steps) and runs the
   checked recipe (``agents.run_recipe``): fits the cloth model (``agents.ClothModel``, CGPDM in the
   held-edge frame), trains a policy inside it (back-propagation through the model's latent rollouts),
   checks model and policy (in the model and on 10 true episodes, counted as real steps) and repairs a
   failed check by refitting in another latent dimension; prints the verdict; evaluates the policy on
   the TRUE simulator beside the scripted min-jerk move and a random policy on seeded goals the
   training and checks never saw — and, on the same goals, inside the model (the reality gap) — prints
   the table (also .md/.csv) and saves the policy and a GIF of it on the true cloth. A failed
   self-check makes the script exit with status 1 (after writing everything).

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

import numpy as np

from cloth_gym.data import (
    ClothDataset,
    collect_datasets,
    export_csv,
    npz_filename,
    save_dataset,
    summary_markdown,
)
from cloth_gym import cli
from cloth_gym.plotting import plot_mesh_frames
from agents.common.seeding import HELD_OUT_SEED_OFFSET
from cgpdm import CGPDM, mean_node_distance

REPO_ROOT = Path(__file__).resolve().parent.parent
QUICKSTART_RANGES_DEG = (30.0, 90.0)
QUICKSTART_N_TRAJECTORIES = 8
N_TRAIN = 6  # of the R = 30° trajectories; the rest are held out
N_FRAMES = 9
SUMMARY: list[str] = []  # what report() printed, written to <out-dir>/summary.md


def report(text: str = "") -> None:
    """Print ``text`` and keep it for summary.md (the README's generated quickstart block)."""
    print(text)
    SUMMARY.append(text)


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
    return cli.parse(parser, argv)


def collect_small_dataset(out_dir: Path, seed: int, workers: int | None) -> tuple[dict[float, ClothDataset], list[Path]]:
    """Collect the quickstart ranges; save each as .npz and in the authors' CSV layout under ``out_dir/data``."""
    datasets = collect_datasets(QUICKSTART_RANGES_DEG, QUICKSTART_N_TRAJECTORIES, seed, workers=workers)
    written = []
    for range_deg, dataset in datasets.items():
        written.append(save_dataset(dataset, out_dir / "data" / npz_filename(range_deg, dataset.n_side)))
        written.append(export_csv(dataset, out_dir / "data", overwrite=True))
    return datasets, written


def save_cloth_frames(dataset: ClothDataset, path: Path, index: int = 0) -> Path:
    """PNG strip of N_FRAMES true frames of trajectory ``index``, evenly spread over its 5 s."""
    gamma, f_y, f_z = dataset.params[index]
    times = np.linspace(0, dataset.n_states - 1, N_FRAMES).round().astype(int)
    title = (
        f"Simulated cloth, oscillation range R = {dataset.range_deg:g}°: "
        f"γ = {np.rad2deg(gamma):.1f}°, f_Y = {f_y:.2f} Hz, f_Z = {f_z:.2f} Hz (held edge in red, grid 0.5 m)"
    )
    dt = dataset.config.get("collection", {}).get("control_dt_s", 0.05)
    return plot_mesh_frames(dataset.Y[index], times, path, title=title, dt=dt)


def fit_and_predict(dataset: ClothDataset, out_dir: Path, seed: int) -> list[Path]:
    """Fit a CGPDM on the first N_TRAIN trajectories, predict the others open loop."""
    model = CGPDM(latent_dim=3, structure="advanced", seed=seed)
    model.fit(list(dataset.Y[:N_TRAIN]), list(dataset.U[:N_TRAIN]))
    report(f"\nCGPDM (d = 3, advanced) fitted on {N_TRAIN} trajectories (R = {dataset.range_deg:g}°): "
           f"{len(model.loss_history) - 1} L-BFGS iterations; final training objective L_y + λ·L_x = "
           f"{model.loss_history[-1]:.1f} (the negative log-likelihood in nats, up to a constant; lower is better)")
    report("\nOpen-loop prediction of the held-out trajectories from their controls alone:\n\n"
           "| held-out trajectory | mean node distance (m) |\n|---|---|")
    for index in range(N_TRAIN, dataset.n_trajectories):
        Y_hat = model.predict(dataset.U[index, :-1])
        report(f"| {index} | {mean_node_distance(dataset.Y[index], Y_hat):.3f} |")
    model_path = out_dir / "cgpdm_r30.pt"
    model.save(model_path)
    times = np.linspace(0, dataset.n_states - 1, N_FRAMES).round().astype(int)
    frames_path = plot_mesh_frames(
        dataset.Y[N_TRAIN], times, out_dir / "cgpdm_prediction.png", predicted=model.predict(dataset.U[N_TRAIN, :-1]),
        title=f"Held-out trajectory {N_TRAIN} (R = {dataset.range_deg:g}°): true (top) vs CGPDM open-loop prediction (bottom)",
    )
    return [model_path, frames_path]


def train_and_evaluate_agent(out_dir: Path, seed: int, agent: str, steps: int, n_goals: int) -> tuple[list[Path], str]:
    """Fit the cloth model on true deadline-transport episodes, train a policy in it, judge it on the true sim.

    ``agent="latent"`` runs the checked recipe (:func:`agents.run_recipe`: self-checks and repair);
    returns the written files and the recipe's status (``"unchecked"`` for PPO)."""
    from agents import SB3Policy, evaluate_on_true_sim, fit_cloth_model, initial_episodes, train_in_surrogate
    from agents.loop.evaluation import HELD_OUT_SEED_OFFSET, save_policy_gif, write_tables
    from agents.loop.recipe import RecipeConfig, run_recipe
    from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask

    task = DeadlineTransportTask()
    env = ClothDeadlineTransportEnv(task=task)
    try:
        data = initial_episodes(env, 8, seed=seed)  # 8 oscillation + 8 noisy min-jerk episodes
    finally:
        env.close()
    status = "unchecked"
    if agent == "latent":
        result = run_recipe(RecipeConfig(seed=seed), data=data, task=task, progress=True)
        model, policy, status = result.model, result.policy, result.status
        chosen = result.attempts[result.chosen]
        name = "LatentPolicy trained in the CGPDM"
        report(f"\nClothModel (CGPDM d = {chosen.latent_dim}, held-edge frame) fitted on {len(data.Ys)} true episodes "
               f"({data.n_steps} real steps), a LatentPolicy trained inside it, checked on "
               f"{result.real_steps - data.n_steps} more real steps: {result.real_steps} real steps in all "
               "(the true-sim data the agent gets)")
        report(result.verdict())
        policy_path = policy.save(out_dir / "latent_policy.pt")
    else:
        model = fit_cloth_model(data.Ys, data.Us, latent_dim=3, seed=seed)
        report(f"\nClothModel (CGPDM d = 3, held-edge frame) fitted on {len(data.Ys)} true episodes "
               f"({data.n_steps} real steps: all the true-sim data the agent gets)")
        trained = train_in_surrogate(model, task, "ppo", steps, n_envs=512, seed=seed, progress=True)
        policy, name = SB3Policy(trained), "PPO trained in the CGPDM surrogate"
        policy_path = out_dir / "ppo_surrogate.zip"
        trained.save(policy_path)
    model_path = model.save(out_dir / "cloth_model_deadline.pt")
    rows = evaluate_on_true_sim({name: policy, "scripted min-jerk": "scripted", "random": "random"}, model, task,
                                n_goals=n_goals, seed=seed + HELD_OUT_SEED_OFFSET, in_surrogate=True)
    md_path, csv_path = write_tables(rows, task, out_dir / "agent_vs_baselines")
    report("\n" + md_path.read_text())
    gif = save_policy_gif(policy, model, task, name, out_dir / "agent_true_cloth.gif", seed + HELD_OUT_SEED_OFFSET)
    return [model_path, policy_path, md_path, csv_path, gif], status


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    datasets, written = collect_small_dataset(args.out_dir, args.seed, args.workers)
    report(f"Simulated oscillation datasets (seed {args.seed}; travel and rise: mean ± std over the trajectories, m):\n")
    report(summary_markdown(datasets))
    showcase = datasets[max(datasets)]  # the widest range moves in both Y and Z
    written.append(save_cloth_frames(showcase, args.out_dir / "cloth_frames.png"))
    if args.docs:
        written.append(save_cloth_frames(showcase, REPO_ROOT / "docs" / "cloth_frames.png"))
    written += fit_and_predict(datasets[min(datasets)], args.out_dir, args.seed)
    status = "unchecked"
    if args.agent_steps > 0:
        files, status = train_and_evaluate_agent(args.out_dir, args.seed, args.agent, args.agent_steps, args.goals)
        written += files
    written.append(write_summary(args.out_dir / "summary.md"))
    if args.docs:
        written.append(write_summary(REPO_ROOT / "docs" / "quickstart_output.md"))
    print("\nWrote:\n" + "\n".join(f"  {path}" for path in written))
    if status == "failed":
        sys.exit("quickstart: the agent's self-check FAILED (see 'Self-check:' above): this run's policy is not to "
                 "be trusted; try another --seed")


def write_summary(path: Path) -> Path:
    """Everything report() printed, as one markdown file (atomic)."""
    from cloth_gym.utils import atomic_open

    with atomic_open(path, "w") as handle:
        handle.write("\n".join(SUMMARY).strip() + "\n")
    return path


if __name__ == "__main__":
    main()
