"""MPC in real time: planner × samples × iterations × horizon / warm start -> ms per control step -> success.

Every row runs the MPC agent (:class:`agents.control.mpc.MPCPolicy` over a fitted
:class:`agents.ClothModel`) on the true ``ClothDeadlineTransport-v1`` sim through
:class:`agents.control.wrappers.LatentObservationWrapper`, on the same seeded goals
(:func:`agents.loop.evaluation.eval_goals`), and reports

- ms per control step, **CPU time of this process** (``time.process_time``, with
  ``torch.set_num_threads(1)``: one core) for the plan (``policy(obs)``), for the latent filter
  (the wrapper's ``step`` minus the sim's own ``step``) and for both together; measured on
  ``--timing-episodes`` episodes per row in ``--rounds`` interleaved rounds (every row once per
  round), best round kept: other processes on a shared machine only ever add time;
- the first control step's plan time separately (the cold plan: no warm start yet);
- success rate ± 95 % CI (:func:`agents.loop.stats.mean_ci`) on ``--goals`` goals, and the filter's
  mean reconstruction error (m).

A second table compares the filters alone (``filter="bfgs"``, the model's 10-iteration
encode, vs Gauss–Newton with 1–3 steps) on the same open-loop min-jerk episodes (every filter
sees the same meshes): ms per filter step and reconstruction error.

The model: ``model.pt`` written by ``python scripts/mbrl.py`` (the model-based loop's last fit),
e.g.::

    python scripts/mbrl.py --iterations 5 --n-samples 96 --out-dir runs/mbrl_bench
    python scripts/bench_mpc.py --model runs/mbrl_bench/model.pt --goals 50 --docs

``--docs`` writes the tables to docs/bench_mpc.md and the rows to docs/bench_mpc.csv (with
``--out-stem STEM``: STEM.md / STEM.csv instead). ``--policy FILE`` adds a row for a saved
:class:`agents.LatentPolicy` acting on the same model (no planning: the "plan" time is its MLP
call), timed the same way.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from agents import ClothModel
from agents.control.baselines import MinJerkController
from agents.control.latent_policy import LatentPolicy
from agents.control.mpc import CEMPlanner, MPCPolicy, MPPIPlanner
from agents.control.wrappers import LatentObservationWrapper
from agents.loop.evaluation import eval_goals
from agents.loop.mbrl import mpc_agent
from agents.loop.rollouts import OpenLoop, Resettable, run_episodes
from agents.loop.stats import mean_ci
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask, cli
from cloth_gym.utils import atomic_open

DOCS = Path(__file__).resolve().parents[1] / "docs"

# name -> (planner class, planner kwargs, wrapper kwargs); horizon = the deadline (20 steps), terminal
# cost over the last 3 steps (as agents.loop.mbrl.mpc_agent). "mpc_agent()" is agents.loop.mbrl.mpc_agent's default.
LIN = {"rollout": "linear", "n_iters": 3, "warm_iters": 1, "warm_std": 0.003, "knot_steps": 5}
SETTINGS: dict[str, tuple[type | None, dict[str, Any], dict[str, Any]]] = {
    "cem-384x3 (compare_agents)": (CEMPlanner, {"n_samples": 384, "n_iters": 3}, {"filter": "bfgs"}),
    "cem-96x3 (old default)": (CEMPlanner, {"n_samples": 96, "n_iters": 3}, {"filter": "bfgs"}),
    "cem-96x3, gn filter": (CEMPlanner, {"n_samples": 96, "n_iters": 3}, {}),
    "cem-32x3/1 warm": (CEMPlanner, {"n_samples": 32, "n_iters": 3, "warm_iters": 1, "warm_std": 0.003,
                                     "knot_steps": 5}, {}),
    "cem-32x3/1 warm, held-edge": (CEMPlanner, {"n_samples": 32, "n_iters": 3, "warm_iters": 1, "warm_std": 0.003,
                                                "knot_steps": 5, "running_cost": "held_edge"}, {}),
    "cem-128x3/1 warm, linear, knots 3": (CEMPlanner, {**LIN, "n_samples": 128, "knot_steps": 3}, {}),
    "cem-256x3/1 warm, linear, knots 3": (CEMPlanner, {**LIN, "n_samples": 256, "knot_steps": 3}, {}),
    "cem-32x3/1 warm, linear": (CEMPlanner, {**LIN, "n_samples": 32}, {}),
    "cem-128x3/1 warm, linear": (CEMPlanner, {**LIN, "n_samples": 128}, {}),
    "mppi-64x3/1 warm, linear": (MPPIPlanner, {**LIN, "n_samples": 64}, {}),
    "mpc_agent()": (None, {}, {}),
}
POLICY_SETTING = "LatentPolicy (no planning)"  # with --policy: a trained policy instead of a planner
REFERENCES = ("cem-384x3 (compare_agents)",)  # slow: success on --reference-goals goals only
REFERENCE = "cem-96x3 (old default)"  # the time ratio column


class _Clock(gym.Wrapper):
    """Adds the CPU time (s) of each ``step`` of the wrapped env to :attr:`step_times`."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.step_times: list[float] = []

    def step(self, action: Any) -> Any:
        start = time.process_time()
        out = self.env.step(action)
        self.step_times.append(time.process_time() - start)
        return out


class _TimedPolicy:
    """A policy whose calls' CPU times (s) are recorded per episode (:attr:`episodes`)."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.episodes = policy, []

    def reset(self) -> None:
        if isinstance(self.policy, Resettable):
            self.policy.reset()
        self.episodes.append([])

    def __call__(self, obs: Any) -> np.ndarray:
        start = time.process_time()
        action = self.policy(obs)
        self.episodes[-1].append(time.process_time() - start)
        return action


POLICY_FILE: list[Path] = []  # --policy, set by main()


MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def make_policy(model: Any, task: Any, name: str, seed: int = 0) -> tuple[Any, dict[str, Any]]:
    """The MPC policy and the wrapper kwargs of the setting ``name`` (terminal cost over the last
    3 steps and the deadline as horizon, as :func:`agents.loop.mbrl.mpc_agent`), or the --policy file's."""
    if name == POLICY_SETTING:
        return LatentPolicy.load(POLICY_FILE[0]), {}
    cls, kwargs, wrapper_kwargs = SETTINGS[name]
    if cls is None:
        return mpc_agent(model, task, seed=seed), wrapper_kwargs
    kwargs = {"horizon": task.episode_steps, "terminal_steps": 3, "seed": seed, **kwargs}
    return MPCPolicy(cls(model, task, **kwargs)), wrapper_kwargs


def run_setting(model: Any, task: Any, name: str, seeds: list[int], goals: list[np.ndarray]) -> dict[str, Any]:
    """Episodes of one setting on the true sim: per-step CPU times (ms) and the episode batch."""
    policy, wrapper_kwargs = make_policy(model, task, name)
    inner = _Clock(ClothDeadlineTransportEnv(task=task))
    outer = _Clock(LatentObservationWrapper(inner, model, **wrapper_kwargs))
    timed = _TimedPolicy(policy)
    try:
        batch = run_episodes(outer, timed, seeds, goal_offsets=goals)
    finally:
        outer.close()
    plan = np.array([t for episode in timed.episodes for t in episode])
    filt = np.array(outer.step_times) - np.array(inner.step_times)
    return {"batch": batch, "plan_ms": 1000 * plan.mean(), "filter_ms": 1000 * filt.mean(),
            "first_plan_ms": 1000 * np.mean([episode[0] for episode in timed.episodes])}


def bench_planners(model: Any, task: Any, names: list[str], n_goals: int, reference_goals: int,
                   timing_episodes: int, rounds: int, seed: int) -> list[dict[str, Any]]:
    seeds, goals = eval_goals(task, seed, n_goals)
    timing: dict[str, list[dict[str, Any]]] = {name: [] for name in names}
    for r in range(rounds):  # interleaved: every setting once per round
        for name in names:
            timing[name].append(run_setting(model, task, name, seeds[:timing_episodes], goals[:timing_episodes]))
            print(f"  timing round {r}: {name}: plan {timing[name][-1]['plan_ms']:.1f} ms, "
                  f"filter {timing[name][-1]['filter_ms']:.1f} ms", file=sys.stderr, flush=True)
    best = {name: min(timing[name], key=lambda t: t["plan_ms"] + t["filter_ms"]) for name in names}
    reference_ms = best[REFERENCE]["plan_ms"] + best[REFERENCE]["filter_ms"] if REFERENCE in best else float("nan")
    rows = []
    for name in names:
        n = min(n_goals, reference_goals) if name in REFERENCES else n_goals
        run = run_setting(model, task, name, seeds[:n], goals[:n])
        batch = run["batch"]
        success = mean_ci(np.asarray(batch.success, dtype=float))
        wrapper_kwargs = make_policy(model, task, name)[1]
        total = best[name]["plan_ms"] + best[name]["filter_ms"]
        rows.append({
            "setting": name, **planner_columns(make_policy(model, task, name)[0]),
            "filter": wrapper_kwargs.get("filter", "gauss_newton"),
            "plan_ms": best[name]["plan_ms"], "filter_ms": best[name]["filter_ms"], "total_ms": total,
            "vs_old_default": total / reference_ms, "first_plan_ms": best[name]["first_plan_ms"],
            "success": success.mean, "success_ci": success.half_width, "goals": n,
            "final_distance_m": float(np.mean(batch.final_distance)),
            "final_speed_mps": float(np.mean(batch.final_speed)),
            "recon_error_m": float(np.nanmean(batch.reconstruction_error)),
        })
        print(f"  {name}: success {success.mean:.2f} ± {success.half_width:.2f} on {n} goals", file=sys.stderr,
              flush=True)
    return rows


def planner_columns(policy: Any) -> dict[str, Any]:
    """The planner's settings as table columns ("–" for a policy that does not plan)."""
    planner = policy.planner if isinstance(policy, MPCPolicy) else None
    if planner is None:
        return dict.fromkeys(("planner", "samples", "iters", "warm_iters", "warm_std_mm", "knot_steps", "horizon",
                              "rollout", "running_cost"), "–")
    return {"planner": type(planner).__name__.replace("Planner", ""), "samples": planner.n_samples,
            "iters": planner.n_iters, "warm_iters": planner.warm_iters, "warm_std_mm": 1000 * planner.warm_std,
            "knot_steps": planner.knot_steps, "horizon": planner.horizon, "rollout": planner.rollout,
            "running_cost": planner.running_cost}


FILTERS = {"bfgs (10 BFGS iterations, old default)": {"filter": "bfgs"},
           "gauss-newton, 1 step (default)": {"gn_steps": 1},
           "gauss-newton, 2 steps": {"gn_steps": 2},
           "gauss-newton, 3 steps": {"gn_steps": 3}}


def bench_filters(model: Any, task: Any, n_episodes: int, rounds: int, seed: int) -> list[dict[str, Any]]:
    """Each filter on the same open-loop min-jerk episodes (min-jerk plus seeded action noise)."""
    seeds, goals = eval_goals(task, seed, n_episodes)
    controller = MinJerkController(task.episode_steps, 0.3)
    results: dict[str, list[tuple[float, float]]] = {name: [] for name in FILTERS}
    for _ in range(rounds):
        for name, kwargs in FILTERS.items():
            inner = _Clock(ClothDeadlineTransportEnv(task=task))
            outer = _Clock(LatentObservationWrapper(inner, model, **kwargs))
            batch = None
            try:
                for i, (s, g) in enumerate(zip(seeds, goals)):
                    part = run_episodes(outer, OpenLoop(controller.plan(g)), [s], goal_offsets=[g],
                                        action_noise=0.01, noise_seed=seed + i)
                    batch = part if batch is None else (batch.extend(part) or batch)
            finally:
                outer.close()
            ms = 1000 * float(np.mean(np.array(outer.step_times) - np.array(inner.step_times)))
            results[name].append((ms, float(np.nanmean(batch.reconstruction_error))))
    reference = min(results[next(iter(FILTERS))])[1]
    rows = []
    for name in FILTERS:
        ms, error = min(results[name])
        rows.append({"filter": name, "filter_ms": ms, "recon_error_m": error, "recon_vs_bfgs": error / reference,
                     "episodes": n_episodes})
    return rows


def markdown(rows: list[dict[str, Any]], filter_rows: list[dict[str, Any]], model_note: str, *, goals: int,
             seed: int, rounds: int, timing_episodes: int) -> str:
    out = io.StringIO()
    out.write(f"MPC on the true `ClothDeadlineTransport-v1` sim (20-step deadline), {goals} seeded goals "
              f"(`agents.loop.evaluation.eval_goals`, seed {seed}); {model_note}. ms per control step: CPU time of "
              f"one process on one core (`torch.set_num_threads(1)`), best of {rounds} interleaved rounds of "
              f"{timing_episodes} episodes; plan = `policy(obs)`, filter = the wrapper's step minus the "
              "sim's; × old default = total relative to the old default's total in the same run; first plan = the "
              "cold plan of step 0 (in the mean too). Horizon = steps to the deadline (≤ 20), terminal cost over "
              "the last 3 steps. iters cold/warm: CEM/MPPI iterations of the first plan / once warm-started "
              "from the shifted previous plan (sampling std `warm std`); knots: perturbations drawn every `knots` "
              "steps and interpolated. Rollout `linear`: samples scored on the "
              "model linearised about the mean sequence (re-linearised every iteration); running cost "
              "`held_edge`: rigid held-edge step reward, meshes decoded only in the 3-step terminal window.\n\n")
    out.write("| setting | planner | samples | iters cold/warm | warm std (mm) | knots | rollout | running cost "
              "| filter | plan ms | filter ms | total ms/step | × old default | first plan ms | success (± 95 % CI) | goals "
              "| final dist (m) | final speed (m/s) | filter recon (m) |\n")
    out.write("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    for r in rows:
        out.write(f"| {r['setting']} | {r['planner']} | {r['samples']} | {r['iters']}/{r['warm_iters']} | "
                  f"{_num(r['warm_std_mm'])} | {r['knot_steps']} | {r['rollout']} | {r['running_cost']} | "
                  f"{r['filter']} | "
                  f"{r['plan_ms']:.1f} | {r['filter_ms']:.1f} | **{r['total_ms']:.1f}** | {r['vs_old_default']:.2f} | "
                  f"{r['first_plan_ms']:.1f} | {r['success']:.2f} ± {r['success_ci']:.2f} | {r['goals']} | "
                  f"{r['final_distance_m']:.3f} | {r['final_speed_mps']:.3f} | {r['recon_error_m']:.4f} |\n")
    if filter_rows:
        n = filter_rows[0]["episodes"]
        out.write(f"\nThe filters alone, on the same {n} open-loop min-jerk episodes (action noise 0.01 m): ms per "
                  f"filter step (dynamics prior + encode + reconstruction), best of {rounds} rounds; mean "
                  "reconstruction error (mean node distance between the observed mesh and the decoded latent).\n\n")
        out.write("| filter | ms per step | recon error (m) | vs bfgs |\n|---|---|---|---|\n")
        for r in filter_rows:
            out.write(f"| {r['filter']} | {r['filter_ms']:.2f} | {r['recon_error_m']:.5f} | "
                      f"{r['recon_vs_bfgs']:.3f} |\n")
    out.write(f"\nGenerated by `python scripts/bench_mpc.py {' '.join(sys.argv[1:])}`.\n")
    return out.getvalue()


def _num(value: Any) -> str:
    return value if isinstance(value, str) else f"{value:.0f}"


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
    parser.add_argument("--model-note", default="the last fit of `python scripts/mbrl.py --iterations 5 --n-samples 96`",
                        help="how the model was made (printed with the table)")
    parser.add_argument("--seed", type=cli.seed(), default=0)
    parser.add_argument("--docs", action="store_true", help="write docs/bench_mpc.md and docs/bench_mpc.csv")
    parser.add_argument("--out-stem", type=cli.output_file(), default=None, help="write STEM.md / STEM.csv (instead of docs/)")
    parser.add_argument("--policy", type=cli.input_file(), default=None, help="a LatentPolicy file acting on --model: one more row")
    args = cli.parse(parser, argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    names = list(SETTINGS) if args.settings is None else [n.strip() for n in args.settings.split(";")]
    if args.policy is not None:
        POLICY_FILE[:] = [args.policy]
        names.append(POLICY_SETTING)
    unknown = [n for n in names if n not in SETTINGS and n != POLICY_SETTING]
    if unknown:
        parser.error(f"unknown settings {unknown}; known: {list(SETTINGS)}")
    model = ClothModel.load(args.model)
    task = DeadlineTransportTask()
    n_train = int(model.model.X.shape[0]) if hasattr(model.model, "X") else "?"
    model_note = f"model `{Path(args.model).name}`: {model!r}, {n_train} training meshes ({args.model_note})"
    filter_rows = bench_filters(model, task, args.filter_episodes, args.rounds, args.seed) \
        if args.filter_episodes > 0 else []
    rows = bench_planners(model, task, names, args.goals, args.reference_goals, args.timing_episodes,
                          args.rounds, args.seed)
    text = markdown(rows, filter_rows, model_note, goals=args.goals, seed=args.seed, rounds=args.rounds,
                    timing_episodes=args.timing_episodes)
    print(text)
    stem = args.out_stem if args.out_stem is not None else (DOCS / "bench_mpc" if args.docs else None)
    if stem is not None:
        with atomic_open(stem.with_suffix(".md"), "w") as fh:
            fh.write(text)
        with atomic_open(stem.with_suffix(".csv"), "w") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
