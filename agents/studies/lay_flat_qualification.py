"""Does the cloth's dynamics decide the lay-flat task? Scripted moves vs a planner with the true dynamics.

    result = run(LayFlatQualificationConfig(goals=50))
    print(report(result))
    write(result, Path("docs"), command="python scripts/qualify_lay_flat.py ...")

On the same seeded goals of ``cloth_gym/ClothLayFlat-v0`` (any :class:`cloth_gym.LayFlatTask`) it
measures the success rate of three controllers, all of which steer the held edge through *knots*
(times in control steps and (Y, Z) positions, m) joined by min-jerk legs, each leg starting and
ending at rest (:func:`knot_path`); every step the action is the clipped move from the hands'
position to the path's next point (:func:`rollout`):

(a) the straight min-jerk move from the start to the goal's final hand position
    (:meth:`LayFlatTask.final_hand_position`), for move durations ``fractions`` of the deadline;
(b) a hand-written two-phase script, "swing over, then lay back": the hands go up and forward to
    ``(Y_final + reach, height)`` in ``swing_steps``, then down and back to the final position in
    ``lay_steps`` and hold. Its four numbers are chosen by a grid search (:data:`TWO_PHASE_GRID`) on
    ``tuning_goals`` goals spread over the goal range (not the judged ones), then fixed for every goal:
    the best a single hand-tuned script does;
(c) the "dynamics oracle" (SoftGym's name): CEM on the true simulator. It plans, per goal, the four
    numbers of (b)'s family, within bounds wider than its grid (:data:`ORACLE_LOW` … :data:`ORACLE_HIGH`),
    scoring every candidate by a full true-sim episode from the reset state; its first population is
    ``oracle_library`` grid points of (b), the best ones of each tuning goal (:meth:`Tuning.library`),
    so the family holds the judged script (b) exactly and what the oracle adds is the per-goal plan on
    the true dynamics; it stops at
    the first iteration whose best candidate beats :attr:`LayFlatQualificationConfig.oracle_stop_cost`.
    Its cost is reported in true steps per episode (all candidate episodes plus the executed one).

Why from reset: PyBullet 3.2.7's ``saveState``/``restoreState`` do not restore a deformable's nodes
(:func:`save_restore_error` measures it; the report states the figure), so the oracle cannot branch
from saved mid-episode states. The simulator is deterministic, so replaying a plan from reset gives
its planned outcome bit for bit (checked for every goal: ``replay_matches``): planning whole
open-loop episodes from the known initial state is the perfect-model planner, and re-planning
mid-episode (by replaying the executed prefix) could not do better without disturbances.

A task qualifies when (a) succeeds on < ``MINJERK_MAX`` of the goals (best duration), (b) on
< ``TWO_PHASE_MAX`` and (c) on >= ``ORACLE_MIN`` (:data:`QUALIFY`). :func:`write` writes the table
(``lay_flat_qualification.md`` with the producing command, ``.csv``) and every episode's finals
(``lay_flat_qualification_goals.csv``). The command line is ``scripts/qualify_lay_flat.py``.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.common import seeding
from agents.loop.stats import mean_ci
from cloth_gym.envs import ClothLayFlatEnv
from cloth_gym.tasks import LayFlatTask
from cloth_gym.utils import atomic_open, atomic_write_csv, check_int, check_real, check_seed

MINJERK_MAX, TWO_PHASE_MAX, ORACLE_MIN = 0.2, 0.5, 0.8
QUALIFY = {"min-jerk": ("<", MINJERK_MAX), "two-phase": ("<", TWO_PHASE_MAX), "oracle": (">=", ORACLE_MIN)}
#: The two-phase script's grid: reach (m ahead of the final hand Y), swing height (Z, m), swing and lay steps.
TWO_PHASE_GRID: dict[str, tuple[float, ...]] = {
    "reach": (0.4, 0.55, 0.7), "height": (1.3, 1.5, 1.7), "swing_steps": (8.0, 11.0, 14.0), "lay_steps": (4.0, 6.0, 8.0)}
#: The oracle's θ: the two-phase script's four numbers (:data:`TWO_PHASE_GRID`), planned per goal within these bounds.
ORACLE_NAMES = tuple(TWO_PHASE_GRID)
ORACLE_LOW = np.array([0.0, 1.1, 3.0, 2.0])
ORACLE_HIGH = np.array([1.0, 2.4, 25.0, 15.0])
UNSTABLE_COST = 100.0  # added to the cost of an episode the simulator flags unstable
TUNING_SEED_OFFSET = 7_919  # the tuning goals' seeds: base seed + this (never among the judged goals' seeds)


@dataclass(frozen=True)
class LayFlatQualificationConfig:
    """Settings of :func:`run` (the flags of ``scripts/qualify_lay_flat.py``).

    ``goals``: seeded goals judged for (a) and (b); ``oracle_goals``: how many of them (the first ones)
    the oracle plans for; ``seed``: base seed of every random choice; ``fractions``: min-jerk move
    durations as fractions of the deadline, in (0, 1]; ``tuning_goals``: goals the two-phase grid is
    tuned on (spread over the goal range, :func:`tuning_goals`); ``oracle_samples`` / ``oracle_iters`` / ``oracle_elites``:
    CEM candidates per iteration, most iterations, elites; ``oracle_library``: the best two-phase grid
    points the first population holds; ``oracle_stop_cost``: stop once the best candidate's cost (see
    :func:`episode_cost`) is below it (< 1 is a success); ``task``: the task judged."""

    goals: int = 50
    oracle_goals: int = 50
    seed: int = 0
    fractions: tuple[float, ...] = (0.3, 0.5, 0.7)
    tuning_goals: int = 6
    oracle_samples: int = 16
    oracle_iters: int = 6
    oracle_elites: int = 4
    oracle_library: int = 12
    oracle_stop_cost: float = 0.5
    task: LayFlatTask = field(default_factory=LayFlatTask)

    def __post_init__(self) -> None:
        for name in ("goals", "tuning_goals", "oracle_samples", "oracle_iters", "oracle_elites", "oracle_library"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        object.__setattr__(self, "oracle_goals", check_int(self.oracle_goals, "oracle_goals", minimum=0,
                                                           maximum=self.goals))
        if self.oracle_elites > self.oracle_samples:
            raise ValueError(f"oracle_elites ({self.oracle_elites}) must be <= oracle_samples ({self.oracle_samples})")
        object.__setattr__(self, "seed", check_seed(self.seed))
        object.__setattr__(self, "oracle_stop_cost", check_real(self.oracle_stop_cost, "oracle_stop_cost",
                                                                "a finite cost > 0", minimum=0.0, strict=True))
        fractions = tuple(check_real(f, "fractions", "a fraction in (0, 1]", minimum=0.0, strict=True, maximum=1.0)
                          for f in self.fractions)
        if not fractions:
            raise ValueError("fractions must hold at least one move duration")
        object.__setattr__(self, "fractions", fractions)
        if not isinstance(self.task, LayFlatTask):
            raise TypeError(f"task must be a LayFlatTask, got {type(self.task).__name__}")


# ----------------------------------------------------------------------------- paths and episodes
Knots = Sequence[tuple[float, Any]]  # (time in control steps, (Y, Z) in m)


def knot_path(knots: Knots, n_steps: int) -> np.ndarray:
    """Hand targets [n_steps, 2] (Y, Z) m at steps 1..n_steps through ``knots`` [(time in steps, (Y, Z))],
    the first at time 0; consecutive knots are joined by min-jerk legs (rest to rest), the last held."""
    times = np.array([float(t) for t, _ in knots])
    points = np.array([np.asarray(p, dtype=np.float64) for _, p in knots])
    if times[0] != 0 or np.any(np.diff(times) <= 0):
        raise ValueError(f"knot times must start at 0 and increase, got {times.tolist()}")
    out = np.empty((n_steps, 2))
    for i in range(1, n_steps + 1):
        leg = int(np.searchsorted(times, i, side="left"))
        if leg >= len(times):
            out[i - 1] = points[-1]
            continue
        tau = (i - times[leg - 1]) / (times[leg] - times[leg - 1])
        s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
        out[i - 1] = points[leg - 1] + (points[leg] - points[leg - 1]) * s
    return out


@dataclass(frozen=True)
class Outcome:
    """One episode's last step: distance (m), speed (m/s), coverage (share), success, unstable, steps taken."""

    distance: float
    speed: float
    coverage: float
    success: bool
    unstable: bool
    steps: int


def episode_cost(outcome: Outcome, task: LayFlatTask) -> float:
    """max(distance / success_threshold, speed / speed_threshold) (+ :data:`UNSTABLE_COST` if unstable):
    below 1 exactly when the episode succeeds."""
    cost = max(outcome.distance / task.success_threshold, outcome.speed / task.speed_threshold)
    return cost + (UNSTABLE_COST if outcome.unstable else 0.0)


def rollout(env: ClothLayFlatEnv, goal_offset: np.ndarray, targets: np.ndarray, seed: int) -> Outcome:
    """One episode of ``env`` (reset with ``seed`` and ``goal_offset``) whose hands chase ``targets``
    [T, 2] (Y, Z): each step's action is (target − hands), clipped by the env."""
    env.reset(seed=int(seed), options={"goal_offset": goal_offset})
    info: dict[str, Any] = {}
    for target in targets:
        ee = env.sim.ee_position
        action = np.asarray(target, dtype=np.float64) - ee[1:]
        _, _, terminated, truncated, info = env.step(action.astype(np.float32))
        if terminated or truncated:
            break
    return Outcome(float(info["distance"]), float(info["speed"]), float(info["coverage"]),
                   bool(info["is_success"]), bool(info["sim_unstable"]), env.elapsed_steps)


def start_position(env: ClothLayFlatEnv) -> np.ndarray:
    """(Y, Z) [2] m of the held edge at reset."""
    return np.asarray(env.config.initial_ee_position, dtype=np.float64)[1:]


def minjerk_knots(env: ClothLayFlatEnv, offset: np.ndarray, fraction: float) -> Knots:
    """(a): straight to the final hand position in ``fraction`` of the deadline."""
    steps = max(1.0, fraction * env.task.deadline_steps)
    return [(0.0, start_position(env)), (steps, env.task.final_hand_position(offset))]


def two_phase_knots(env: ClothLayFlatEnv, offset: np.ndarray, reach: float, height: float, swing_steps: float,
                    lay_steps: float) -> Knots:
    """(b): swing over to (Y_final + reach, height) in ``swing_steps``, lay back to the final position in ``lay_steps``."""
    final = env.task.final_hand_position(offset)
    return [(0.0, start_position(env)), (swing_steps, (final[0] + reach, height)),
            (swing_steps + lay_steps, final)]


def oracle_knots(env: ClothLayFlatEnv, offset: np.ndarray, theta: np.ndarray) -> Knots:
    """(c)'s family: :func:`two_phase_knots` of θ (:data:`ORACLE_NAMES`)."""
    return two_phase_knots(env, offset, *(float(v) for v in theta))


# ----------------------------------------------------------------------------- the controllers
@dataclass
class Batch:
    """Outcomes of one controller on a list of goals, with its cost in true steps and wall time (s)."""

    name: str
    goals: list[np.ndarray] = field(default_factory=list)
    outcomes: list[Outcome] = field(default_factory=list)
    true_steps: list[int] = field(default_factory=list)  # per episode, planning included
    wall: float = 0.0
    notes: dict[str, Any] = field(default_factory=dict)


def judge(env: ClothLayFlatEnv, name: str, goals: Sequence[np.ndarray], seeds: Sequence[int],
          knots_of: Callable[[np.ndarray], Knots]) -> Batch:
    """Run one open-loop knot script per goal."""
    start, batch = time.perf_counter(), Batch(name)
    for goal, seed in zip(goals, seeds):
        outcome = rollout(env, goal, knot_path(knots_of(goal), env.task.deadline_steps), seed)
        batch.goals.append(goal)
        batch.outcomes.append(outcome)
        batch.true_steps.append(outcome.steps)
    batch.wall = time.perf_counter() - start
    return batch


@dataclass(frozen=True)
class Tuning:
    """The two-phase grid on the tuning goals: ``params`` [P] grid points (reach, height, swing, lay) and
    ``costs`` [P, G] (:func:`episode_cost`, < 1 = success) per point and tuning goal."""

    params: list[tuple[float, ...]]
    costs: np.ndarray

    @property
    def best(self) -> tuple[float, ...]:
        """The script judged as (b): most tuning goals solved, then the lowest mean cost."""
        wins = (self.costs < 1).sum(axis=1)
        order = np.lexsort((self.costs.mean(axis=1), -wins))
        return self.params[int(order[0])]

    def library(self, size: int) -> list[tuple[float, ...]]:
        """Up to ``size`` distinct grid points for the oracle's first population: each tuning goal's best,
        then each one's second best, … (so the scripts that suit different goals are all there)."""
        ranks = np.argsort(self.costs, axis=0, kind="stable")  # [P, G]
        chosen: list[int] = []
        for rank in ranks:
            for point in rank:
                if int(point) not in chosen and len(chosen) < size:
                    chosen.append(int(point))
        return [self.params[i] for i in chosen]


def tune_two_phase(env: ClothLayFlatEnv, goals: Sequence[np.ndarray], seeds: Sequence[int]) -> Tuning:
    """Every :data:`TWO_PHASE_GRID` point on the tuning goals (one true episode each)."""
    params = [tuple(p) for p in itertools.product(*TWO_PHASE_GRID.values())]
    costs = np.empty((len(params), len(goals)))
    for i, point in enumerate(params):
        for j, (goal, seed) in enumerate(zip(goals, seeds)):
            outcome = rollout(env, goal, knot_path(two_phase_knots(env, goal, *point), env.task.deadline_steps), seed)
            costs[i, j] = episode_cost(outcome, env.task)
    return Tuning(params, costs)


@dataclass(frozen=True)
class OraclePlan:
    """The oracle's plan for one goal: θ, its planned outcome, the executed one, candidate episodes run."""

    theta: np.ndarray
    planned: Outcome
    executed: Outcome
    candidates: int
    iterations: int


def plan_oracle(env: ClothLayFlatEnv, goal: np.ndarray, seed: int, library: Sequence[np.ndarray],
                config: LayFlatQualificationConfig, rng: np.random.Generator) -> OraclePlan:
    """CEM over the oracle's θ for one goal on the true sim (every candidate a full episode from reset)."""
    task, steps = env.task, env.task.deadline_steps

    def score(theta: np.ndarray) -> tuple[float, Outcome]:
        outcome = rollout(env, goal, knot_path(oracle_knots(env, goal, theta), steps), seed)
        return episode_cost(outcome, task), outcome

    population = np.array(library[: config.oracle_samples], dtype=np.float64)
    best: tuple[float, np.ndarray, Outcome] | None = None
    candidates, iterations = 0, 0
    for _ in range(config.oracle_iters):
        results = [score(theta) for theta in population]
        candidates += len(population)
        iterations += 1
        costs = np.array([c for c, _ in results])
        order = np.argsort(costs, kind="stable")
        if best is None or costs[order[0]] < best[0]:
            best = (float(costs[order[0]]), population[order[0]].copy(), results[order[0]][1])
        if best[0] < config.oracle_stop_cost:
            break
        elites = population[order[: config.oracle_elites]]
        mean = elites.mean(axis=0)
        std = np.maximum(elites.std(axis=0), (ORACLE_HIGH - ORACLE_LOW) * 0.02)
        population = np.clip(mean + std * rng.standard_normal((config.oracle_samples, len(mean))),
                             ORACLE_LOW, ORACLE_HIGH)
        population[0] = best[1]  # keep the best so far (re-scored: the sim is deterministic, it costs one episode)
    assert best is not None
    executed = score(best[1])[1]
    return OraclePlan(best[1], best[2], executed, candidates, iterations)


def save_restore_error(config: LayFlatQualificationConfig | None = None, steps: int = 10) -> float:
    """Largest node error (m) after PyBullet's ``restoreState`` of a state saved mid-episode: swing the
    cloth for ``steps``, save, take five more steps, restore, compare with the saved mesh (0 would mean
    the deformable's state is restored)."""
    task = (config or LayFlatQualificationConfig()).task
    env = ClothLayFlatEnv(task=dataclasses.replace(task, deadline_steps=max(task.deadline_steps, steps + 5)))
    try:
        env.reset(seed=0, options={"goal_offset": np.zeros(2)})
        for _ in range(steps):
            env.step(np.array([0.08, 0.02], dtype=np.float32))
        import pybullet

        client, cloth, _ = env.sim.bullet_handles

        def nodes() -> np.ndarray:  # the engine's nodes (env.sim.mesh is the env's copy, not reread)
            return np.asarray(client.getMeshData(cloth, -1, flags=pybullet.MESH_DATA_SIMULATION_MESH)[1])

        saved = nodes()
        state = client.saveState()
        for _ in range(5):
            env.step(np.array([-0.08, -0.05], dtype=np.float32))
        client.restoreState(state)
        return float(np.abs(nodes() - saved).max())
    finally:
        env.close()


# ----------------------------------------------------------------------------- the study
@dataclass
class LayFlatQualificationResult:
    """What :func:`run` measured: one :class:`Batch` per controller row, the tuned two-phase parameters,
    the save/restore check (m) and the config."""

    config: LayFlatQualificationConfig
    batches: list[Batch]
    two_phase_params: tuple[float, ...]
    save_restore_error: float
    wall: float


def goal_seeds(config: LayFlatQualificationConfig) -> tuple[list[int], list[np.ndarray]]:
    """The judged goals: env seeds (:func:`agents.common.seeding.evaluation_env_seeds`) and offsets [2] (m)."""
    seeds = seeding.evaluation_env_seeds(config.seed, config.goals)
    return seeds, [config.task.sample_goal_offset(np.random.default_rng(s)) for s in seeds]


def tuning_goals(config: LayFlatQualificationConfig) -> tuple[list[int], list[np.ndarray]]:
    """The two-phase tuning goals: ΔY at the ``tuning_goals`` mid-quantiles of the goal range,
    (i + ½) / n of the way from −goal_range[0] to +goal_range[0] (ΔZ = 0), so that the script is tuned
    over the whole range; env seeds base + :data:`TUNING_SEED_OFFSET` + i (the seed does not change
    the episode: the reset state is fixed and the goal is given)."""
    n, half = config.tuning_goals, config.task.goal_range[0]
    seeds = [config.seed + TUNING_SEED_OFFSET + i for i in range(n)]
    return seeds, [np.array([-half + 2 * half * (i + 0.5) / n, 0.0]) for i in range(n)]


def run(config: LayFlatQualificationConfig, progress: Callable[[str], None] | None = None) -> LayFlatQualificationResult:
    """Measure (a), (b) and (c) on the seeded goals (see the module docstring)."""
    say = progress or (lambda _: None)
    start = time.perf_counter()
    env = ClothLayFlatEnv(task=config.task)
    try:
        seeds, goals = goal_seeds(config)
        batches = []
        for fraction in config.fractions:
            batches.append(judge(env, f"min-jerk, move = {fraction:g} × deadline", goals, seeds,
                                 functools.partial(minjerk_knots, env, fraction=fraction)))
            say(summary_line(batches[-1]))
        tune_seeds, tune_offsets = tuning_goals(config)
        tick = time.perf_counter()
        tuning = tune_two_phase(env, tune_offsets, tune_seeds)
        params = tuning.best
        say(f"two-phase grid ({len(tuning.params)} points × {len(tune_offsets)} tuning goals) in "
            f"{time.perf_counter() - tick:.0f} s: best {dict(zip(TWO_PHASE_GRID, params))}, solving "
            f"{int((tuning.costs[tuning.params.index(params)] < 1).sum())} of them")
        batch = judge(env, "two-phase script (swing over, lay back)", goals, seeds,
                      lambda g: two_phase_knots(env, g, *params))
        batch.notes["tuning_episodes"] = tuning.costs.size
        batches.append(batch)
        say(summary_line(batch))
        if config.oracle_goals:
            library = [np.array(p, dtype=np.float64) for p in tuning.library(config.oracle_library)]
            oracle = Batch("dynamics oracle: CEM on the true sim")
            tick = time.perf_counter()
            matches = []
            for i in range(config.oracle_goals):
                plan = plan_oracle(env, goals[i], seeds[i], library, config, np.random.default_rng([config.seed, 2, i]))
                oracle.goals.append(goals[i])
                oracle.outcomes.append(plan.executed)
                oracle.true_steps.append((plan.candidates + 1) * config.task.deadline_steps)
                matches.append(plan.executed == plan.planned)
                say(f"oracle goal {i + 1}/{config.oracle_goals}: ΔY = {goals[i][0]:+.3f} m, success "
                    f"{plan.executed.success}, distance {plan.executed.distance:.3f} m, speed {plan.executed.speed:.3f} "
                    f"m/s, {plan.candidates} candidates in {plan.iterations} iterations, "
                    f"{time.perf_counter() - tick:.0f} s")
            oracle.wall = time.perf_counter() - tick
            oracle.notes["replay_matches"] = int(sum(matches))
            batches.append(oracle)
            say(summary_line(oracle))
    finally:
        env.close()
    error = save_restore_error(config)
    return LayFlatQualificationResult(config, batches, params, error, time.perf_counter() - start)


def sweep(config: LayFlatQualificationConfig, deadlines: Sequence[int],
          progress: Callable[[str], None] | None = None) -> list[LayFlatQualificationResult]:
    """:func:`run` once per deadline (``config.task`` with ``deadline_steps`` replaced): how the deadline
    moves each controller, to choose the task's deadline by the criteria instead of by hand."""
    say = progress or (lambda _: None)
    results = []
    for steps in deadlines:
        task = dataclasses.replace(config.task, deadline_steps=check_int(steps, "deadlines", minimum=1))
        say(f"--- deadline {task.deadline_steps} steps")
        results.append(run(dataclasses.replace(config, task=task), progress))
    return results


# ----------------------------------------------------------------------------- report
def row(batch: Batch) -> dict[str, Any]:
    """The table row of a batch: success (mean ± 95 % CI), finals, coverage, true steps per episode, wall."""
    outcomes = batch.outcomes
    values = {name: [getattr(o, name) for o in outcomes] for name in ("success", "distance", "speed", "coverage")}
    success = mean_ci(np.asarray(values["success"], dtype=np.float64))
    return {
        "controller": batch.name,
        "goals": len(outcomes),
        "success": success.mean,
        "success_ci": success.half_width,
        "distance_m": float(np.mean(values["distance"])),
        "distance_ci_m": mean_ci(values["distance"]).half_width,
        "speed_mps": float(np.mean(values["speed"])),
        "coverage": float(np.mean(values["coverage"])),
        "true_steps_per_episode": float(np.mean(batch.true_steps)),
        "unstable": int(sum(o.unstable for o in outcomes)),
        "wall_s": round(batch.wall, 1),
    }


def summary_line(batch: Batch) -> str:
    r = row(batch)
    return (f"{r['controller']}: success {r['success']:.2f} ± {r['success_ci']:.2f} on {r['goals']} goals, distance "
            f"{r['distance_m']:.3f} m, speed {r['speed_mps']:.3f} m/s, coverage {r['coverage']:.2f}, "
            f"{r['true_steps_per_episode']:.0f} true steps per episode, {r['wall_s']:.0f} s")


def verdicts(result: LayFlatQualificationResult) -> dict[str, tuple[float, bool]]:
    """Per criterion of :data:`QUALIFY`: (the measured success rate, whether it meets the bound);
    min-jerk is judged by its best duration; the oracle only if it ran."""
    by_kind: dict[str, list[float]] = {"min-jerk": [], "two-phase": [], "oracle": []}
    for batch in result.batches:
        kind = "min-jerk" if batch.name.startswith("min-jerk") else "two-phase" if batch.name.startswith(
            "two-phase") else "oracle"
        by_kind[kind].append(row(batch)["success"])
    out = {}
    for kind, rates in by_kind.items():
        if rates:
            rate = max(rates)
            op, bound = QUALIFY[kind]
            out[kind] = (rate, rate < bound if op == "<" else rate >= bound)
    return out


def report(result: LayFlatQualificationResult, command: str | None = None) -> str:
    """Markdown: caption (task, criteria), the table, the verdicts, the tuned script, the oracle's checks."""
    task, config = result.config.task, result.config
    lines = []
    if command:
        lines += [f"Produced by `{command}` ({result.wall / 60:.0f} min on one core).", ""]
    lines += [
        f"Lay flat on the true sim ({task.deadline_steps} steps = {task.deadline_steps * task.dt:g} s; table top "
        f"Z = {task.table_top:g} m, Y ∈ [{task.table_near_y:g}, {task.table_far_y:g}] m; goal: free edge at Y = "
        f"{task.nominal_far_y:g} ± {task.goal_range[0]:g} m; success: mean node distance < {task.success_threshold:g} m "
        f"and mean node speed < {task.speed_threshold:g} m/s at the last step); mean ± 95 % CI over the goals", "",
        "| controller | goals | success rate | final distance (m) | final speed (m/s) | coverage | true steps per "
        "episode | unstable | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for batch in result.batches:
        r = row(batch)
        lines.append(f"| {r['controller']} | {r['goals']} | {r['success']:.2f} ± {r['success_ci']:.2f} | "
                     f"{r['distance_m']:.3f} ± {r['distance_ci_m']:.3f} | {r['speed_mps']:.3f} | {r['coverage']:.2f} | "
                     f"{r['true_steps_per_episode']:.0f} | {r['unstable']} | {r['wall_s']:.0f} |")
    lines.append("")
    for kind, (rate, ok) in verdicts(result).items():
        op, bound = QUALIFY[kind]
        lines.append(f"- {kind}: {rate:.2f} (needs {op} {bound:g}): {'met' if ok else 'NOT met'}")
    params = ", ".join(f"{k} = {v:g}" for k, v in zip(TWO_PHASE_GRID, result.two_phase_params))
    two_phase = next((b for b in result.batches if b.name.startswith("two-phase")), None)
    tuned_on = two_phase.notes.get("tuning_episodes", 0) if two_phase else 0
    lines += [
        f"- two-phase script: {params} (reach and height in m, steps of {task.dt:g} s), the best of the "
        f"{int(np.prod([len(v) for v in TWO_PHASE_GRID.values()]))}-point grid on {config.tuning_goals} tuning goals "
        f"({tuned_on} true episodes, not counted in its row)",
    ]
    oracle = next((b for b in result.batches if b.name.startswith("dynamics oracle")), None)
    if oracle is not None:
        lines.append(
            f"- oracle: CEM over the two-phase script's 4 numbers per goal (bounds {_bounds()}), ≤ {config.oracle_iters} iterations × {config.oracle_samples} "
            f"candidates (the first population: {config.oracle_library} two-phase grid points, the best of each tuning goal in turn), stopping at "
            f"cost < {config.oracle_stop_cost:g}; every candidate a full episode from reset; its replayed plan gave "
            f"the planned outcome on {oracle.notes['replay_matches']} of {len(oracle.outcomes)} goals")
    lines.append(f"- PyBullet saveState/restoreState on the cloth: largest node error after a restore "
                 f"{result.save_restore_error:.3f} m (the deformable's nodes are not restored)")
    return "\n".join(lines) + "\n"


def sweep_report(results: Sequence[LayFlatQualificationResult], command: str | None = None) -> str:
    """Markdown: one row per deadline, each criterion's rate and whether it is met."""
    lines = []
    if command:
        wall = sum(r.wall for r in results)
        lines += [f"Produced by `{command}` ({wall / 60:.0f} min on one core).", ""]
    first = results[0].config
    lines += [f"Lay-flat qualification per deadline: min-jerk (best of {len(first.fractions)} durations) and the "
              f"two-phase script on {first.goals} goals, the oracle on the first {first.oracle_goals}; ✓ = the "
              "criterion is met", "",
              "| deadline (steps) | deadline (s) | min-jerk (< 0.2) | two-phase (< 0.5) | oracle (≥ 0.8) | oracle true "
              "steps per episode | qualifies |", "|---|---|---|---|---|---|---|"]
    for result in results:
        task, marks = result.config.task, verdicts(result)
        cells = [f"{marks[k][0]:.2f} {'✓' if marks[k][1] else '✗'}" if k in marks else "–"
                 for k in ("min-jerk", "two-phase", "oracle")]
        oracle = next((b for b in result.batches if b.name.startswith("dynamics oracle")), None)
        steps = f"{np.mean(oracle.true_steps):.0f}" if oracle is not None else "–"
        ok = len(marks) == 3 and all(m[1] for m in marks.values())
        lines.append(f"| {task.deadline_steps} | {task.deadline_steps * task.dt:g} | {' | '.join(cells)} | {steps} | "
                     f"{'yes' if ok else 'no'} |")
    return "\n".join(lines) + "\n"


def _bounds() -> str:
    return ", ".join(f"{name} ∈ [{lo:g}, {hi:g}]" for name, lo, hi in zip(ORACLE_NAMES, ORACLE_LOW, ORACLE_HIGH))


def write(result: LayFlatQualificationResult, out_dir: Path, command: str | None = None,
          name: str = "lay_flat_qualification") -> list[Path]:
    """``name``.md (:func:`report`), ``name``.csv (the rows) and ``name``_goals.csv (every episode), atomically."""
    out_dir = Path(out_dir)
    paths = [out_dir / f"{name}.md", out_dir / f"{name}.csv", out_dir / f"{name}_goals.csv"]
    with atomic_open(paths[0], "w") as fh:
        fh.write(report(result, command))
    atomic_write_csv(paths[1], [row(b) for b in result.batches])
    with atomic_open(paths[2], "w") as fh:
        out = csv.writer(fh)
        out.writerow(["controller", "goal_dy_m", "final_distance_m", "final_speed_mps", "coverage", "success",
                      "true_steps"])
        for batch in result.batches:
            for goal, o, steps in zip(batch.goals, batch.outcomes, batch.true_steps):
                out.writerow([batch.name, f"{goal[0]:.4f}", f"{o.distance:.5f}", f"{o.speed:.5f}", f"{o.coverage:.3f}",
                              int(o.success), steps])
    return paths


def write_sweep(results: Sequence[LayFlatQualificationResult], out_dir: Path, command: str | None = None) -> list[Path]:
    """Each deadline's files (:func:`write`, named ``lay_flat_qualification_d<N>``) and
    ``lay_flat_deadline_sweep.md`` (:func:`sweep_report`), atomically."""
    paths = [path for r in results for path in write(r, out_dir, command,
                                                     name=f"lay_flat_qualification_d{r.config.task.deadline_steps}")]
    paths.append(Path(out_dir) / "lay_flat_deadline_sweep.md")
    with atomic_open(paths[-1], "w") as fh:
        fh.write(sweep_report(results, command))
    return paths
