"""MPC in real time: planner × samples × iterations × horizon / warm start -> ms per control step -> success.

    result = run_mpc_benchmark(MPCBenchmarkConfig(model=Path("runs/mbrl_bench/model.pt"), goals=50))
    print(report_mpc_benchmark(result, command="python scripts/bench_mpc.py ..."))
    write_mpc_benchmark(result, Path("docs/bench_mpc"), command="...")  # STEM.md, STEM.csv

Every row runs the MPC agent (:class:`agents.control.mpc.MPCPolicy` over a fitted
:class:`agents.ClothModel`) on the true ``ClothDeadlineTransport-v1`` sim through
:class:`agents.control.wrappers.LatentObservationWrapper`, on the same seeded goals
(:func:`agents.loop.evaluation.eval_goals`), and reports

- ms per control step, **CPU time of this process** (``time.process_time``, with
  ``torch.set_num_threads(1)``: one core) for the plan (``policy(obs)``), for the latent filter
  (the wrapper's ``step`` minus the sim's own ``step``) and for both together; measured on
  ``timing_episodes`` episodes per row in ``rounds`` interleaved rounds (every row once per
  round), best round kept: other processes on a shared machine only ever add time;
- the first control step's plan time separately (the cold plan: no warm start yet);
- success rate ± 95 % CI (:func:`agents.loop.stats.mean_ci`) on ``goals`` goals, and the filter's
  mean reconstruction error (m).

A second table compares the filters alone (``filter="bfgs"``, the model's 10-iteration
encode, vs Gauss–Newton with 1–3 steps) on the same open-loop min-jerk episodes (every filter
sees the same meshes): ms per filter step and reconstruction error.

The model: ``model.pt`` written by ``python scripts/mbrl.py`` (the model-based loop's last fit).
``policy`` adds a row for a saved :class:`agents.LatentPolicy` acting on the same model (no planning:
the "plan" time is its MLP call), timed the same way. The script is ``scripts/bench_mpc.py``.
"""

from __future__ import annotations

import io
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.control.baselines import MinJerkController
from agents.control.latent_policy import LatentPolicy
from agents.control.mpc import CEMPlanner, MPCPolicy, MPPIPlanner
from agents.control.wrappers import LatentObservationWrapper
from agents.loop.evaluation import eval_goals
from agents.loop.mbrl import mpc_agent
from agents.loop.rollouts import EpisodeBatch, OpenLoop, Resettable, run_episodes
from agents.loop.stats import mean_ci
from agents.model.cloth_model import ClothModel
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask
from cloth_gym.utils import atomic_open, atomic_write_csv, check_int, check_seed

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
POLICY_SETTING = "LatentPolicy (no planning)"  # with a policy file: a trained policy instead of a planner
REFERENCES = ("cem-384x3 (compare_agents)",)  # slow: success on reference_goals goals only
REFERENCE = "cem-96x3 (old default)"  # the time ratio column
DEFAULT_MODEL_NOTE = "the last fit of `python scripts/mbrl.py --iterations 5 --n-samples 96`"

FILTERS: dict[str, dict[str, Any]] = {"bfgs (10 BFGS iterations, old default)": {"filter": "bfgs"},
           "gauss-newton, 1 step (default)": {"gn_steps": 1},
           "gauss-newton, 2 steps": {"gn_steps": 2},
           "gauss-newton, 3 steps": {"gn_steps": 3}}


def unknown_settings(names: list[str] | tuple[str, ...]) -> list[str]:
    """The names that are neither a key of :data:`SETTINGS` nor :data:`POLICY_SETTING`."""
    return [n for n in names if n not in SETTINGS and n != POLICY_SETTING]


@dataclass(frozen=True)
class MPCBenchmarkConfig:
    """Settings of :func:`run_mpc_benchmark` (the flags of ``scripts/bench_mpc.py``).

    ``model``: a ClothModel file; ``goals``: seeded goals per row for the success rate (``reference_goals``
    for the slow :data:`REFERENCES` rows); ``timing_episodes``/``rounds``: episodes per timing round and
    interleaved rounds (best kept); ``filter_episodes``: episodes of the filter table (0: skip);
    ``settings``: the rows, names of :data:`SETTINGS` (None: all); ``model_note``: how the model was made
    (printed with the table); ``seed``: goals and planner seed; ``policy``: a LatentPolicy file acting on
    ``model`` (one more row, :data:`POLICY_SETTING`)."""

    model: Path
    goals: int = 50
    reference_goals: int = 10
    timing_episodes: int = 2
    rounds: int = 3
    filter_episodes: int = 5
    settings: tuple[str, ...] | None = None
    model_note: str = DEFAULT_MODEL_NOTE
    seed: int = 0
    policy: Path | None = None

    def __post_init__(self) -> None:
        for name in ("goals", "reference_goals", "timing_episodes", "rounds"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        object.__setattr__(self, "filter_episodes", check_int(self.filter_episodes, "filter_episodes", minimum=0))
        object.__setattr__(self, "seed", check_seed(self.seed))
        object.__setattr__(self, "model", Path(self.model))
        if self.policy is not None:
            object.__setattr__(self, "policy", Path(self.policy))
        if self.settings is not None:
            object.__setattr__(self, "settings", tuple(self.settings))
            unknown = unknown_settings(self.settings)
            if unknown:
                raise ValueError(f"unknown settings {unknown}; known: {list(SETTINGS)}")

    @property
    def names(self) -> list[str]:
        """The rows in order: ``settings`` (or every setting), then the policy's row with a policy file."""
        names = list(SETTINGS) if self.settings is None else list(self.settings)
        return names + [POLICY_SETTING] if self.policy is not None else names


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
        self.policy = policy
        self.episodes: list[list[float]] = []

    def reset(self) -> None:
        if isinstance(self.policy, Resettable):
            self.policy.reset()
        self.episodes.append([])

    def __call__(self, obs: Any) -> np.ndarray:
        start = time.process_time()
        action = self.policy(obs)
        self.episodes[-1].append(time.process_time() - start)
        return action


def make_policy(model: Any, task: Any, name: str, seed: int = 0,
                policy_file: Path | None = None) -> tuple[Any, dict[str, Any]]:
    """The MPC policy and the wrapper kwargs of the setting ``name`` (terminal cost over the last
    3 steps and the deadline as horizon, as :func:`agents.loop.mbrl.mpc_agent`), or ``policy_file``'s
    LatentPolicy for :data:`POLICY_SETTING`."""
    if name == POLICY_SETTING:
        if policy_file is None:
            raise ValueError(f"the setting {POLICY_SETTING!r} needs a policy file")
        return LatentPolicy.load(policy_file), {}
    cls, kwargs, wrapper_kwargs = SETTINGS[name]
    if cls is None:
        return mpc_agent(model, task, seed=seed), wrapper_kwargs
    kwargs = {"horizon": task.episode_steps, "terminal_steps": 3, "seed": seed, **kwargs}
    return MPCPolicy(cls(model, task, **kwargs)), wrapper_kwargs


def run_setting(model: Any, task: Any, name: str, seeds: list[int], goals: list[np.ndarray],
                policy_file: Path | None = None) -> dict[str, Any]:
    """Episodes of one setting on the true sim: per-step CPU times (ms) and the episode batch."""
    policy, wrapper_kwargs = make_policy(model, task, name, policy_file=policy_file)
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
                   timing_episodes: int, rounds: int, seed: int,
                   policy_file: Path | None = None) -> list[dict[str, Any]]:
    """One row per setting: best-round timings, then the success on ``n_goals`` goals (progress on stderr)."""
    seeds, goals = eval_goals(task, seed, n_goals)
    timing: dict[str, list[dict[str, Any]]] = {name: [] for name in names}
    for r in range(rounds):  # interleaved: every setting once per round
        for name in names:
            timing[name].append(run_setting(model, task, name, seeds[:timing_episodes], goals[:timing_episodes],
                                            policy_file))
            print(f"  timing round {r}: {name}: plan {timing[name][-1]['plan_ms']:.1f} ms, "
                  f"filter {timing[name][-1]['filter_ms']:.1f} ms", file=sys.stderr, flush=True)
    best = {name: min(timing[name], key=lambda t: t["plan_ms"] + t["filter_ms"]) for name in names}
    reference_ms = best[REFERENCE]["plan_ms"] + best[REFERENCE]["filter_ms"] if REFERENCE in best else float("nan")
    rows = []
    for name in names:
        n = min(n_goals, reference_goals) if name in REFERENCES else n_goals
        run = run_setting(model, task, name, seeds[:n], goals[:n], policy_file)
        batch = run["batch"]
        success = mean_ci(np.asarray(batch.success, dtype=float))
        policy, wrapper_kwargs = make_policy(model, task, name, policy_file=policy_file)
        total = best[name]["plan_ms"] + best[name]["filter_ms"]
        rows.append({
            "setting": name, **planner_columns(policy),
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


def bench_filters(model: Any, task: Any, n_episodes: int, rounds: int, seed: int) -> list[dict[str, Any]]:
    """Each filter on the same open-loop min-jerk episodes (min-jerk plus seeded action noise)."""
    seeds, goals = eval_goals(task, seed, n_episodes)
    controller = MinJerkController(task.episode_steps, 0.3)
    results: dict[str, list[tuple[float, float]]] = {name: [] for name in FILTERS}
    for _ in range(rounds):
        for name, kwargs in FILTERS.items():
            inner = _Clock(ClothDeadlineTransportEnv(task=task))
            outer = _Clock(LatentObservationWrapper(inner, model, **kwargs))
            batch: EpisodeBatch | None = None
            try:
                for i, (s, g) in enumerate(zip(seeds, goals)):
                    part = run_episodes(outer, OpenLoop(controller.plan(g)), [s], goal_offsets=[g],
                                        action_noise=0.01, noise_seed=seed + i)
                    if batch is None:
                        batch = part
                    else:
                        batch.extend(part)
            finally:
                outer.close()
            if batch is None:
                raise ValueError("bench_filters needs n_episodes >= 1")
            ms = 1000 * float(np.mean(np.array(outer.step_times) - np.array(inner.step_times)))
            results[name].append((ms, float(np.nanmean(batch.reconstruction_error))))
    reference = min(results[next(iter(FILTERS))])[1]
    rows = []
    for name in FILTERS:
        ms, error = min(results[name])
        rows.append({"filter": name, "filter_ms": ms, "recon_error_m": error, "recon_vs_bfgs": error / reference,
                     "episodes": n_episodes})
    return rows


@dataclass
class MPCBenchmarkResult:
    """The planner rows (one per ``config.names``), the filter rows (empty with ``filter_episodes=0``) and
    the model's caption (file name, repr, training meshes, ``config.model_note``)."""

    config: MPCBenchmarkConfig
    rows: list[dict[str, Any]] = field(default_factory=list)
    filter_rows: list[dict[str, Any]] = field(default_factory=list)
    model_note: str = ""


def run_mpc_benchmark(config: MPCBenchmarkConfig) -> MPCBenchmarkResult:
    """The filter table, then the planner table (progress on stderr). Torch runs on one thread (restored
    after), seeded with ``config.seed``."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(config.seed)
        model = ClothModel.load(config.model)
        task = DeadlineTransportTask()
        n_train = int(model.model.X.shape[0]) if hasattr(model.model, "X") else "?"
        model_note = f"model `{config.model.name}`: {model!r}, {n_train} training meshes ({config.model_note})"
        filter_rows = bench_filters(model, task, config.filter_episodes, config.rounds, config.seed) \
            if config.filter_episodes > 0 else []
        rows = bench_planners(model, task, config.names, config.goals, config.reference_goals,
                              config.timing_episodes, config.rounds, config.seed, config.policy)
    finally:
        torch.set_num_threads(previous)
    return MPCBenchmarkResult(config, rows, filter_rows, model_note)


def report_mpc_benchmark(result: MPCBenchmarkResult, command: str) -> str:
    """The two tables (Markdown, a caption before each), ending with ``Generated by `command`.``"""
    config, rows, filter_rows = result.config, result.rows, result.filter_rows
    out = io.StringIO()
    out.write(f"MPC on the true `ClothDeadlineTransport-v1` sim (20-step deadline), {config.goals} seeded goals "
              f"(`agents.loop.evaluation.eval_goals`, seed {config.seed}); {result.model_note}. ms per control step: "
              f"CPU time of one process on one core (`torch.set_num_threads(1)`), best of {config.rounds} "
              f"interleaved rounds of {config.timing_episodes} episodes; plan = `policy(obs)`, filter = the "
              "wrapper's step minus the "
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
                  f"filter step (dynamics prior + encode + reconstruction), best of {config.rounds} rounds; mean "
                  "reconstruction error (mean node distance between the observed mesh and the decoded latent).\n\n")
        out.write("| filter | ms per step | recon error (m) | vs bfgs |\n|---|---|---|---|\n")
        for r in filter_rows:
            out.write(f"| {r['filter']} | {r['filter_ms']:.2f} | {r['recon_error_m']:.5f} | "
                      f"{r['recon_vs_bfgs']:.3f} |\n")
    out.write(f"\nGenerated by `{command}`.\n")
    return out.getvalue()


def _num(value: Any) -> str:
    return value if isinstance(value, str) else f"{value:.0f}"


def write_mpc_benchmark(result: MPCBenchmarkResult, stem: Path, command: str) -> None:
    """``STEM.md`` (:func:`report_mpc_benchmark`) and ``STEM.csv`` (the planner rows), atomically."""
    with atomic_open(stem.with_suffix(".md"), "w") as fh:
        fh.write(report_mpc_benchmark(result, command))
    atomic_write_csv(stem.with_suffix(".csv"), result.rows)
