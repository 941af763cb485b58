"""Quickstart: the project's whole pipeline at small scale (``scripts/quickstart.py``).

    result = run_quickstart(QuickstartConfig(out_dir=Path("outputs/quickstart")))  # prints as it goes
    Path("outputs/quickstart/summary.md").write_text(report_quickstart(result))

It
1. collects a small oscillation dataset with the PyBullet cloth (2 ranges × 8 trajectories
   × 100 steps at 20 Hz) and saves it as .npz files and in the authors' CSV layout;
2. saves a PNG strip of true cloth frames from one oscillation;
3. fits an advanced CGPDM (d = 3) on 6 trajectories of the R = 30° range, predicts the
   2 held-out trajectories open loop from their control sequences alone, reports the
   paper's error (mean node distance, m) and saves the model and a true-vs-predicted strip;
4. the agent (``agent_steps > 0``): collects 16 true episodes of the deadline-transport task (320 real
   steps) and runs the checked recipe (:func:`agents.loop.recipe.run_recipe`; ``agent="ppo"``: PPO in the
   batched surrogate instead), evaluates the policy on the TRUE simulator beside the scripted min-jerk
   move and a random policy on seeded goals the training and checks never saw — and, on the same goals,
   inside the model (the reality gap) — reports the table (also .md/.csv) and saves the policy and a GIF
   of it on the true cloth.

Every text it reports is printed (``echo``) and kept in :attr:`QuickstartResult.summary`;
:func:`report_quickstart` joins them (``summary.md``, the README's quickstart block).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from agents.common.seeding import HELD_OUT_SEED_OFFSET
from cgpdm import CGPDM, mean_node_distance
from cloth_gym.data import ClothDataset, collect_datasets, export_csv, npz_filename, save_dataset, summary_markdown
from cloth_gym.plotting import plot_mesh_frames
from cloth_gym.utils import check_int, check_seed

QUICKSTART_RANGES_DEG = (30.0, 90.0)
QUICKSTART_N_TRAJECTORIES = 8
N_TRAIN = 6  # of the R = 30° trajectories; the rest are held out
N_FRAMES = 9
AGENTS = ("latent", "ppo")


@dataclass(frozen=True)
class QuickstartConfig:
    """Settings of :func:`run_quickstart` (the flags of ``scripts/quickstart.py``).

    ``out_dir``: output folder; ``seed``: base seed of every random choice (below
    :data:`agents.common.seeding.HELD_OUT_SEED_OFFSET`); ``workers``: processes for data collection
    (None: all CPUs); ``agent``: ``"latent"`` (the checked recipe) or ``"ppo"`` (PPO in the surrogate,
    ``agent_steps`` steps); ``agent_steps``: 0 skips the agent part; ``goals``: seeded true-sim evaluation
    goals; ``frames_copy``: a second path for the cloth-frames strip (the script's ``--docs``)."""

    out_dir: Path = Path("outputs/quickstart")
    seed: int = 0
    workers: int | None = None
    agent: str = "latent"
    agent_steps: int = 300_000
    goals: int = 20
    frames_copy: Path | None = None

    def __post_init__(self) -> None:
        seed = check_seed(self.seed)
        if seed >= HELD_OUT_SEED_OFFSET:
            raise ValueError(f"seed must be below {HELD_OUT_SEED_OFFSET} (the held-out seeds), got {seed}")
        object.__setattr__(self, "seed", seed)
        if self.workers is not None:
            object.__setattr__(self, "workers", check_int(self.workers, "workers", minimum=1))
        if self.agent not in AGENTS:
            raise ValueError(f"agent must be one of {list(AGENTS)}, got {self.agent!r}")
        object.__setattr__(self, "agent_steps", check_int(self.agent_steps, "agent_steps", minimum=0))
        object.__setattr__(self, "goals", check_int(self.goals, "goals", minimum=1))
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        if self.frames_copy is not None:
            object.__setattr__(self, "frames_copy", Path(self.frames_copy))


@dataclass
class QuickstartResult:
    """What the run reported (in order), the files it wrote and the agent's recipe status (``"unchecked"``
    for PPO or without the agent part; ``"failed"``: a self-check failed, the policy is not to be trusted)."""

    config: QuickstartConfig
    summary: list[str] = field(default_factory=list)
    written: list[Path] = field(default_factory=list)
    status: str = "unchecked"


Report = Callable[[str], None]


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


def fit_and_predict(dataset: ClothDataset, out_dir: Path, seed: int, report: Report) -> list[Path]:
    """Fit a CGPDM on the first N_TRAIN trajectories, predict the others open loop."""
    model = CGPDM(latent_dim=3, structure="advanced", seed=seed)
    model.fit(list(dataset.Y[:N_TRAIN]), list(dataset.U[:N_TRAIN]))
    report(f"\nCGPDM (d = 3, advanced) fitted on {N_TRAIN} trajectories (R = {dataset.range_deg:g}°): "
           f"{len(model.loss_history) - 1} L-BFGS iterations; final training objective L_y + λ·L_x = "
           f"{model.loss_history[-1]:.1f} (the negative log-likelihood in nats, up to a constant; lower is better)")
    report("\nOpen-loop prediction of the held-out trajectories from their controls alone:\n\n"
           "| held-out trajectory | mean node distance (m) |\n|---|---|")
    predicted = {index: cast(np.ndarray, model.predict(dataset.U[index, :-1]))  # the mean alone (no return_var)
                 for index in range(N_TRAIN, dataset.n_trajectories)}
    for index, Y_hat in predicted.items():
        report(f"| {index} | {mean_node_distance(dataset.Y[index], Y_hat):.3f} |")
    model_path = out_dir / "cgpdm_r30.pt"
    model.save(model_path)
    times = np.linspace(0, dataset.n_states - 1, N_FRAMES).round().astype(int)
    frames_path = plot_mesh_frames(
        dataset.Y[N_TRAIN], times, out_dir / "cgpdm_prediction.png", predicted=predicted[N_TRAIN],
        title=f"Held-out trajectory {N_TRAIN} (R = {dataset.range_deg:g}°): true (top) vs CGPDM open-loop prediction (bottom)",
    )
    return [model_path, frames_path]


def train_and_evaluate_agent(out_dir: Path, seed: int, agent: str, steps: int, n_goals: int,
                             report: Report) -> tuple[list[Path], str]:
    """Fit the cloth model on true deadline-transport episodes, train a policy in it, judge it on the true sim.

    ``agent="latent"`` runs the checked recipe (:func:`agents.loop.recipe.run_recipe`: self-checks and repair);
    returns the written files and the recipe's status (``"unchecked"`` for PPO)."""
    from agents.control.sb3 import SB3Policy, train_in_surrogate
    from agents.loop.evaluation import evaluate_on_true_sim, save_policy_gif, write_tables
    from agents.loop.mbrl import initial_episodes
    from agents.loop.recipe import RecipeConfig, run_recipe
    from agents.model.presets import fit_cloth_model
    from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask

    task = DeadlineTransportTask()
    env = ClothDeadlineTransportEnv(task=task)
    try:
        data = initial_episodes(env, 8, seed=seed)  # 8 oscillation + 8 noisy min-jerk episodes
    finally:
        env.close()
    status = "unchecked"
    model: Any
    policy: Any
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


def run_quickstart(config: QuickstartConfig, echo: Report | None = print) -> QuickstartResult:
    """Steps 1–4 (the agent part only with ``agent_steps > 0``): each reported text goes to ``echo``
    (None: silent) and :attr:`QuickstartResult.summary`; the files written under ``out_dir`` (and
    ``frames_copy``) are listed in :attr:`QuickstartResult.written`."""
    result = QuickstartResult(config)

    def report(text: str = "") -> None:
        if echo is not None:
            echo(text)
        result.summary.append(text)

    datasets, written = collect_small_dataset(config.out_dir, config.seed, config.workers)
    result.written = written  # extended below
    report(f"Simulated oscillation datasets (seed {config.seed}; travel and rise: mean ± std over the "
           "trajectories, m):\n")
    report(summary_markdown(datasets))
    showcase = datasets[max(datasets)]  # the widest range moves in both Y and Z
    written.append(save_cloth_frames(showcase, config.out_dir / "cloth_frames.png"))
    if config.frames_copy is not None:
        written.append(save_cloth_frames(showcase, config.frames_copy))
    written += fit_and_predict(datasets[min(datasets)], config.out_dir, config.seed, report)
    if config.agent_steps > 0:
        files, result.status = train_and_evaluate_agent(config.out_dir, config.seed, config.agent,
                                                        config.agent_steps, config.goals, report)
        written += files
    return result


def report_quickstart(result: QuickstartResult) -> str:
    """Everything the run reported, as one Markdown text (``summary.md``, the README's quickstart block)."""
    return "\n".join(result.summary).strip() + "\n"
