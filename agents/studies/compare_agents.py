"""Model-based vs model-free on the deadline transport, judged on the true sim (``scripts/compare_agents.py``).

    config = CompareAgentsConfig(goals=50, out_dir=Path("outputs/compare_agents"))
    result = run_compare_agents(config)            # or in stages: "mbrl" and "sac" (two processes), then "table"
    print(report_compare_agents(result))

- learning curves (true-sim success rate and final distance vs real env steps) of the model-based
  loop (:mod:`agents.loop.mbrl`, CEM MPC in a CGPDM ClothModel) and of SAC trained directly on the true
  sim (budget ``sac_steps``);
- a final table on ``goals`` seeded goals the loop never saw (evaluation seed ``seed`` + 1000;
  mean ± 95 % CI, and every latent agent also inside its model on the same goals: the reality gap):
  the loop's last agent, the recipe's ``LatentPolicy`` (in a d = ``POLICY_LATENT_DIM`` CGPDM of the same
  episodes) and PPO trained in the loop's CGPDM, SAC on the true sim,
  PPO in a PCALinear surrogate (same data, what the CGPDM buys), the scripted min-jerk move and a
  random policy.

Each stage keeps its state under ``out_dir``: the loop in ``mbrl/`` (:func:`agents.loop.mbrl.run_mbrl`,
resumed from its checkpoint), SAC's curve in ``sac_curve.json`` and its policy in ``sac_true_sim.pt``
(weights + JSON settings, :mod:`agents.control.policy_io`; reloaded without unpickling, unlike SB3's
``.zip``); the table stage reads the loop's state only from its verified checkpoint
(:func:`agents.loop.mbrl.load_checkpoint`) and writes ``curves.json`` and ``learning_curves.png``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.control.latent_policy import LatentPolicyConfig, train_latent_policy
from agents.control.policy_io import load_policy, save_policy
from agents.control.sb3 import SB3Policy, train_in_surrogate, train_on_true_sim
from agents.loop.evaluation import (
    HELD_OUT_SEED_OFFSET,
    SCRIPTED,
    OnRawEnv,
    eval_goals,
    evaluate_on_true_sim,
    markdown_table,
)
from agents.loop.mbrl import (
    CHECKPOINT,
    POLICY_LATENT_DIM,
    MBRLConfig,
    fit_cloth_model,
    load_checkpoint,
    mpc_agent,
    run_mbrl,
)
from agents.loop.rollouts import EpisodeBatch, run_episodes
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask
from cloth_gym.utils import atomic_open, check_int, check_seed

SAC_POLICY = "sac_true_sim.pt"  # agents.control.policy_io format (never an SB3 .zip: that unpickles on load)
STAGES = ("all", "mbrl", "sac", "table")


@dataclass(frozen=True)
class CompareAgentsConfig:
    """Settings of :func:`run_compare_agents` (the flags of ``scripts/compare_agents.py``).

    ``goals``: seeded goals of the final table; ``curve_goals``: goals per learning-curve point;
    ``iterations``/``initial_episodes``/``n_samples``: the model-based loop (:class:`agents.loop.mbrl.MBRLConfig`;
    ``n_samples``: CEM samples of the MPC agent); ``sac_steps``: true-sim steps of model-free SAC, judged
    every ``sac_eval_every`` steps, ``sac_batch_size`` (None: :mod:`agents.control.sb3`'s) and
    ``sac_train_freq``; ``ppo_steps``: surrogate steps of PPO; ``seed``: below
    :data:`agents.loop.evaluation.HELD_OUT_SEED_OFFSET`; ``out_dir``: the stages' state and outputs."""

    goals: int = 50
    curve_goals: int = 10
    iterations: int = 2
    initial_episodes: int = 6
    sac_steps: int = 2_000
    sac_eval_every: int = 500
    sac_batch_size: int | None = None
    sac_train_freq: int = 1
    ppo_steps: int = 200_000
    n_samples: int = 64
    seed: int = 0
    out_dir: Path = Path("outputs/compare_agents")

    def __post_init__(self) -> None:
        for name in ("goals", "curve_goals", "iterations", "initial_episodes", "sac_steps", "sac_eval_every",
                     "sac_train_freq", "ppo_steps", "n_samples"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        if self.sac_batch_size is not None:
            object.__setattr__(self, "sac_batch_size", check_int(self.sac_batch_size, "sac_batch_size", minimum=1))
        seed = check_seed(self.seed)
        if seed >= HELD_OUT_SEED_OFFSET:
            raise ValueError(f"seed must be below {HELD_OUT_SEED_OFFSET} (the held-out seeds), got {seed}")
        object.__setattr__(self, "seed", seed)
        object.__setattr__(self, "out_dir", Path(self.out_dir))


def sac_curve(task: DeadlineTransportTask, *, seed: int, curve_goals: int, total_steps: int, eval_every: int,
              train_freq: int, batch_size: int | None, out_dir: Path) -> tuple[list[dict[str, Any]], Any]:
    """SAC trained on the true sim for ``total_steps`` steps, judged on ``curve_goals`` goals every ``eval_every``
    steps; the learning curve's points and the agent (saved as ``out_dir / SAC_POLICY``)."""
    seeds, goals = eval_goals(task, seed, curve_goals)
    env = ClothDeadlineTransportEnv(task=task)
    points: list[dict[str, Any]] = []

    def evaluate(agent: Any, steps: int) -> None:
        batch = run_episodes(env, SB3Policy(agent), seeds, goal_offsets=goals)
        points.append({"real_steps": steps, **{k: v for k, v in batch.summary().items() if k != "steps"}})
        print(f"SAC on the true sim: {steps} steps -> success {points[-1]['success_rate']:.2f}", flush=True)

    overrides = {"train_freq": train_freq}
    if batch_size is not None:
        overrides["batch_size"] = batch_size
    agent = train_on_true_sim(task, "sac", total_steps, seed=seed, progress=True,
                              eval_every=eval_every, eval_fn=evaluate, **overrides)
    env.close()
    save_policy(agent, out_dir / SAC_POLICY)
    return points, agent


def plot_curves(curves: dict[str, list[dict[str, Any]]], path: Path) -> None:
    """Success rate and final distance vs real env steps per curve, as a PNG, atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, pts in curves.items():
        steps = [p["real_steps"] for p in pts]
        axes[0].plot(steps, [p["success_rate"] for p in pts], "o-", label=name)
        axes[1].plot(steps, [p["final_distance"] for p in pts], "o-", label=name)
    axes[0].set_ylabel("true-sim success rate")
    axes[1].set_ylabel("true-sim final distance (m)")
    for ax in axes:
        ax.set_xlabel("real (true-sim) env steps")
        ax.set_xscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=120)
    plt.close(fig)


@dataclass
class CompareAgentsResult:
    """The table stage: the final table's rows (:func:`agents.loop.evaluation.evaluate_on_true_sim`), the
    learning curves (name -> points) and the task they were judged on."""

    config: CompareAgentsConfig
    rows: list[dict[str, Any]]
    curves: dict[str, list[dict[str, Any]]]
    task: DeadlineTransportTask


def run_mbrl_stage(config: CompareAgentsConfig) -> None:
    """The model-based loop under ``out_dir/mbrl`` (resumed from its checkpoint when there is one)."""
    out = config.out_dir
    mbrl = MBRLConfig(iterations=config.iterations, initial_episodes=config.initial_episodes,
                      eval_goals=config.curve_goals, n_samples=config.n_samples, seed=config.seed)
    run_mbrl(mbrl, out / "mbrl", resume=(out / "mbrl" / CHECKPOINT).exists())


def run_sac_stage(config: CompareAgentsConfig, task: DeadlineTransportTask) -> list[dict[str, Any]]:
    """SAC on the true sim: its curve (also ``out_dir/sac_curve.json``) and policy (``out_dir/SAC_POLICY``)."""
    sac_points, _ = sac_curve(task, seed=config.seed, curve_goals=config.curve_goals, total_steps=config.sac_steps,
                              eval_every=config.sac_eval_every, train_freq=config.sac_train_freq,
                              batch_size=config.sac_batch_size, out_dir=config.out_dir)
    with atomic_open(config.out_dir / "sac_curve.json", "w") as fh:
        json.dump(sac_points, fh, indent=1)
    return sac_points


def run_table_stage(config: CompareAgentsConfig, task: DeadlineTransportTask) -> CompareAgentsResult:
    """The curves (``out_dir/curves.json``, ``learning_curves.png``) and the final table from the saved
    loop and SAC stages: the surrogates are fitted on the loop's last model's episodes and trained here."""
    out = config.out_dir
    sac_agent = load_policy(out / SAC_POLICY)
    _, log, data, _ = load_checkpoint(out / "mbrl")
    mbrl_points = [{"real_steps": r["real_steps"], "success_rate": r["success_rate"],
                    "final_distance": r["final_distance"]} for r in log]
    curves = {"model-based (CGPDM + CEM MPC)": mbrl_points,
              "SAC on the true sim": json.loads((out / "sac_curve.json").read_text())}
    with atomic_open(out / "curves.json", "w") as fh:
        json.dump(curves, fh, indent=1)
    plot_curves(curves, out / "learning_curves.png")

    seed = config.seed
    n_fit = log[-1]["n_fit_episodes"]  # the loop's last model: a deterministic fit on these episodes
    cgpdm_model = fit_cloth_model(data.Ys[:n_fit], data.Us[:n_fit], kind="cgpdm", seed=seed)
    data = EpisodeBatch(Ys=data.Ys[:n_fit], Us=data.Us[:n_fit])
    pca_model = fit_cloth_model(data.Ys, data.Us, kind="pca", latent_dim=3)
    ppo_cgpdm = train_in_surrogate(cgpdm_model, task, "ppo", config.ppo_steps, n_envs=512, seed=seed)
    ppo_pca = train_in_surrogate(pca_model, task, "ppo", config.ppo_steps, n_envs=512, seed=seed)
    # the recipe: a LatentPolicy in a d = POLICY_LATENT_DIM model of the same episodes
    policy_model = fit_cloth_model(data.Ys, data.Us, kind="cgpdm", latent_dim=POLICY_LATENT_DIM, seed=seed)
    latent, _ = train_latent_policy(policy_model, task, LatentPolicyConfig(seed=seed))
    steps = sum(len(U) for U in data.Us)  # real steps behind these models
    eval_seed = seed + HELD_OUT_SEED_OFFSET  # the loop evaluated on the first 10 goals of seed
    rows = evaluate_on_true_sim({
        f"model-based: CEM MPC in the CGPDM ({steps} real steps)": mpc_agent(cgpdm_model, task, config.n_samples,
                                                                              seed=seed),
        f"PPO in the CGPDM surrogate ({steps} real steps)": SB3Policy(ppo_cgpdm),
        "scripted min-jerk": SCRIPTED,
        "random": "random",
        f"SAC on the true sim ({config.sac_steps} real steps)": OnRawEnv(SB3Policy(sac_agent)),
    }, cgpdm_model, task, n_goals=config.goals, seed=eval_seed, in_surrogate=True)
    rows += evaluate_on_true_sim({f"LatentPolicy trained in the CGPDM, d = {POLICY_LATENT_DIM} ({steps} real steps)": latent},
                                 policy_model, task, n_goals=config.goals, seed=eval_seed, in_surrogate=True)
    rows += evaluate_on_true_sim({f"PPO in the PCALinear surrogate ({steps} real steps)": SB3Policy(ppo_pca)},
                                 pca_model, task, n_goals=config.goals, seed=eval_seed, in_surrogate=True)
    return CompareAgentsResult(config, rows, curves, task)


def run_compare_agents(config: CompareAgentsConfig, stage: str = "all") -> CompareAgentsResult | None:
    """The stages ``stage`` names (``"all"``: loop, SAC, table) on one torch thread (restored after);
    the table's result, None for the ``"mbrl"`` and ``"sac"`` stages. Progress and the loop's time
    on stdout."""
    import torch

    if stage not in STAGES:
        raise ValueError(f"stage must be one of {list(STAGES)}, got {stage!r}")
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        config.out_dir.mkdir(parents=True, exist_ok=True)
        task = DeadlineTransportTask()
        start = time.perf_counter()
        if stage in ("all", "mbrl"):
            run_mbrl_stage(config)
            print(f"model-based loop: {time.perf_counter() - start:.0f} s", flush=True)
        if stage in ("all", "sac"):
            run_sac_stage(config, task)
        if stage in ("mbrl", "sac"):
            return None
        return run_table_stage(config, task)
    finally:
        torch.set_num_threads(previous)


def report_compare_agents(result: CompareAgentsResult) -> str:
    """The final table (Markdown, :func:`agents.loop.evaluation.markdown_table`)."""
    return markdown_table(result.rows, result.task)
