"""Model-based vs model-free on the deadline transport, judged on the true sim.

- learning curves (true-sim success rate and final distance vs real env steps) of the model-based
  loop (:mod:`agents.loop.mbrl`, CEM MPC in a CGPDM ClothModel) and of SAC trained directly on the true
  sim (budget ``--sac-steps``);
- a final table on ``--goals`` seeded goals the loop never saw (evaluation seed ``--seed`` + 1000;
  mean ± 95 % CI, and every latent agent also inside its model on the same goals: the reality gap):
  the loop's last agent, the recipe's ``LatentPolicy`` (in a d = ``POLICY_LATENT_DIM`` CGPDM of the same
  episodes) and PPO trained in the loop's CGPDM, SAC on the true sim,
  PPO in a PCALinear surrogate (same data, what the CGPDM buys), the scripted min-jerk move and a
  random policy.

    OMP_NUM_THREADS=1 python scripts/compare_agents.py --goals 50
    # or in stages: --stage mbrl & --stage sac in two processes, then --stage table

Writes ``learning_curves.png``, ``compare_agents.md``/``.csv``, ``curves.json`` (with ``--docs`` also into
docs/, beside the loop's log as docs/mbrl_log.json) and the SAC agent's
policy (``sac_true_sim.pt``: weights + JSON settings, :mod:`agents.control.policy_io`; reloaded without
unpickling, unlike SB3's ``.zip``) under ``--out-dir``. ``--stage table`` reads the loop's state only
from its verified checkpoint (:func:`agents.loop.mbrl.load_checkpoint`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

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
    write_tables,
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
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask, cli
from cloth_gym.utils import atomic_open

REPO_ROOT = Path(__file__).resolve().parent.parent
SAC_POLICY = "sac_true_sim.pt"  # agents.control.policy_io format (never an SB3 .zip: that unpickles on load)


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
    return cli.parse(parser, argv)


def sac_curve(task, *, seed: int, curve_goals: int, total_steps: int, eval_every: int, train_freq: int,
              batch_size: int | None, out_dir: Path) -> tuple[list[dict], object]:
    """SAC trained on the true sim for ``total_steps`` steps, judged on ``curve_goals`` goals every ``eval_every``
    steps; the learning curve's points and the agent (saved as ``out_dir / SAC_POLICY``)."""
    seeds, goals = eval_goals(task, seed, curve_goals)
    env = ClothDeadlineTransportEnv(task=task)
    points: list[dict] = []

    def evaluate(agent, steps):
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


def plot_curves(curves: dict[str, list[dict]], path: Path) -> None:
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


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    torch.set_num_threads(1)
    out = args.out_dir
    out.mkdir(parents=True, exist_ok=True)
    task = DeadlineTransportTask()
    start = time.perf_counter()
    if args.stage in ("all", "mbrl"):
        config = MBRLConfig(iterations=args.iterations, initial_episodes=args.initial_episodes,
                            eval_goals=args.curve_goals, n_samples=args.n_samples, seed=args.seed)
        run_mbrl(config, out / "mbrl", resume=(out / "mbrl" / CHECKPOINT).exists())
        print(f"model-based loop: {time.perf_counter() - start:.0f} s", flush=True)
    if args.stage in ("all", "sac"):
        sac_points, _ = sac_curve(task, seed=args.seed, curve_goals=args.curve_goals, total_steps=args.sac_steps,
                                  eval_every=args.sac_eval_every, train_freq=args.sac_train_freq,
                                  batch_size=args.sac_batch_size, out_dir=args.out_dir)
        with atomic_open(out / "sac_curve.json", "w") as fh:
            json.dump(sac_points, fh, indent=1)
    if args.stage in ("mbrl", "sac"):
        return []
    sac_agent = load_policy(out / SAC_POLICY)
    _, log, data, _ = load_checkpoint(out / "mbrl")
    mbrl_points = [{"real_steps": r["real_steps"], "success_rate": r["success_rate"],
                    "final_distance": r["final_distance"]} for r in log]
    curves = {"model-based (CGPDM + CEM MPC)": mbrl_points,
              "SAC on the true sim": json.loads((out / "sac_curve.json").read_text())}
    with atomic_open(out / "curves.json", "w") as fh:
        json.dump(curves, fh, indent=1)
    plot_curves(curves, out / "learning_curves.png")

    n_fit = log[-1]["n_fit_episodes"]  # the loop's last model: a deterministic fit on these episodes
    cgpdm_model = fit_cloth_model(data.Ys[:n_fit], data.Us[:n_fit], kind="cgpdm", seed=args.seed)
    data = EpisodeBatch(Ys=data.Ys[:n_fit], Us=data.Us[:n_fit])
    pca_model = fit_cloth_model(data.Ys, data.Us, kind="pca", latent_dim=3)
    ppo_cgpdm = train_in_surrogate(cgpdm_model, task, "ppo", args.ppo_steps, n_envs=512, seed=args.seed)
    ppo_pca = train_in_surrogate(pca_model, task, "ppo", args.ppo_steps, n_envs=512, seed=args.seed)
    # the recipe: a LatentPolicy in a d = POLICY_LATENT_DIM model of the same episodes
    policy_model = fit_cloth_model(data.Ys, data.Us, kind="cgpdm", latent_dim=POLICY_LATENT_DIM, seed=args.seed)
    latent, _ = train_latent_policy(policy_model, task, LatentPolicyConfig(seed=args.seed))
    steps = sum(len(U) for U in data.Us)  # real steps behind these models
    eval_seed = args.seed + HELD_OUT_SEED_OFFSET  # the loop evaluated on the first 10 goals of args.seed
    rows = evaluate_on_true_sim({
        f"model-based: CEM MPC in the CGPDM ({steps} real steps)": mpc_agent(cgpdm_model, task, args.n_samples,
                                                                              seed=args.seed),
        f"PPO in the CGPDM surrogate ({steps} real steps)": SB3Policy(ppo_cgpdm),
        "scripted min-jerk": SCRIPTED,
        "random": "random",
        f"SAC on the true sim ({args.sac_steps} real steps)": OnRawEnv(SB3Policy(sac_agent)),
    }, cgpdm_model, task, n_goals=args.goals, seed=eval_seed, in_surrogate=True)
    rows += evaluate_on_true_sim({f"LatentPolicy trained in the CGPDM, d = {POLICY_LATENT_DIM} ({steps} real steps)": latent},
                                 policy_model, task, n_goals=args.goals, seed=eval_seed, in_surrogate=True)
    rows += evaluate_on_true_sim({f"PPO in the PCALinear surrogate ({steps} real steps)": SB3Policy(ppo_pca)},
                                 pca_model, task, n_goals=args.goals, seed=eval_seed, in_surrogate=True)
    print("\n" + markdown_table(rows, task))
    write_tables(rows, task, out / "compare_agents")
    if args.docs:
        docs = REPO_ROOT / "docs"
        write_tables(rows, task, docs / "compare_agents")
        with atomic_open(docs / "curves.json", "w") as fh:
            json.dump(curves, fh, indent=1)
        with atomic_open(docs / "mbrl_log.json", "w") as fh:  # the loop's own export (config + log), as written
            fh.write((out / "mbrl" / "log.json").read_text())
    print(f"total {time.perf_counter() - start:.0f} s; wrote {out}")
    return rows


if __name__ == "__main__":
    main()
