"""Which cloth model predicts the cloth laid on the table? Open-loop errors on held-out lay-flat episodes.

    result = run(LayFlatModelConfig())
    print(report(result))
    write(result, Path("docs"), command="python scripts/lay_flat_model_study.py ...")

The data are true episodes of ``cloth_gym/ClothLayFlat-v0`` (any :class:`cloth_gym.LayFlatTask`)
driven by two-phase "swing over, lay back" scripts (:func:`agents.studies.lay_flat_qualification.two_phase_knots`)
whose four numbers are drawn uniformly from :data:`SCRIPT_LOW` … :data:`SCRIPT_HIGH` per episode, to
a seeded goal, with Gaussian action noise (``action_noise`` m per step): episodes that land the
cloth on the table, some well and some badly, as a policy in training would. The controls ``U``
are the held edge's applied moves (Y, Z) (after the env's clipping and its table floor).

Every candidate (:data:`CANDIDATES`: a model kind, a frame, a latent dimension) is fitted on the
first ``train_episodes`` and predicts each of the ``test_episodes`` held-out ones open loop from
its controls and initial held edge; the table gives the mean node distance (m) over the episode
and at its last step (the laid cloth), each a mean ± 95 % CI over the held-out episodes, and the
fit's CPU time. Every random choice derives from ``seed`` (one ``SeedSequence`` per episode).

The true cloth's own sensitivity bounds what any model can do: each held-out episode is run again
with its action noise re-drawn (same goal, script and initial state; :data:`REDRAW_STREAM`), and its
**spread** is the mean node distance (m) between the two laid cloths. An episode that spreads more
than the target is at a tipping point (a few millimetres of hand motion decide whether the cloth
lands on the table or slides off it); the table also gives every model's final error on the
episodes that do not (the steady ones).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.loop.stats import mean_ci
from agents.model.cloth_model import ClothModel
from agents.model.presets import fit_options, make_inner_model
from agents.studies.lay_flat_qualification import knot_path, two_phase_knots
from cgpdm.metrics import mean_node_distance
from cloth_gym.envs import ClothLayFlatEnv
from cloth_gym.tasks import LayFlatTask
from cloth_gym.utils import atomic_open, atomic_write_csv, check_int, check_real, check_seed

#: The scripts' (reach m, swing height m, swing steps, lay steps) are drawn uniformly in this box.
SCRIPT_LOW = np.array([0.3, 1.3, 8.0, 3.0])
SCRIPT_HIGH = np.array([0.8, 1.8, 16.0, 10.0])
#: (kind, frame, latent dimension) of each candidate model.
CANDIDATES: tuple[tuple[str, str, int], ...] = (
    ("pca", "held_edge", 6), ("cgpdm", "held_edge", 6), ("cgpdm", "held_edge", 10),
    ("cgpdm", "world", 6), ("cgpdm", "world", 10), ("cgpdm", "held_edge_xy", 6), ("cgpdm", "held_edge_xy", 10))
#: The target open-loop error (m) of the laid cloth, and the spread below which a held-out episode is steady.
TARGET_M = 0.03
#: The third word of the ``SeedSequence`` of an episode's re-drawn action noise (``[seed, i, REDRAW_STREAM]``).
REDRAW_STREAM = 1


@dataclass(frozen=True)
class LayFlatModelConfig:
    """Settings of :func:`run` (the flags of ``scripts/lay_flat_model_study.py``): episodes to fit on and
    to test on, the exploration ``action_noise`` (m per step), the fit's ``max_iter``, the base ``seed``,
    the ``candidates`` (:data:`CANDIDATES` layout) and the ``task``."""

    train_episodes: int = 24
    test_episodes: int = 10
    action_noise: float = 0.01
    max_iter: int = 150
    seed: int = 0
    candidates: tuple[tuple[str, str, int], ...] = CANDIDATES
    task: LayFlatTask = field(default_factory=LayFlatTask)

    def __post_init__(self) -> None:
        for name in ("train_episodes", "test_episodes", "max_iter"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        object.__setattr__(self, "seed", check_seed(self.seed))
        object.__setattr__(self, "action_noise", check_real(self.action_noise, "action_noise",
                                                            "a finite std in [0, 0.1] m", minimum=0.0, maximum=0.1))
        if not isinstance(self.task, LayFlatTask):
            raise TypeError(f"task must be a LayFlatTask, got {type(self.task).__name__}")
        candidates = tuple((str(kind), str(frame), check_int(d, "candidates latent_dim", minimum=1))
                           for kind, frame, d in self.candidates)
        if not candidates:
            raise ValueError("candidates must hold at least one (kind, frame, latent_dim)")
        for kind, frame, d in candidates:
            ClothModel(make_inner_model(kind, d), frame=frame)  # refuse an unknown kind or frame now
        object.__setattr__(self, "candidates", candidates)

    @property
    def real_steps(self) -> int:
        """True steps of the fitted episodes."""
        return self.train_episodes * self.task.deadline_steps


@dataclass(frozen=True)
class Episodes:
    """World-frame meshes ``Ys`` [T+1, D] (m) and applied held-edge moves ``Us`` [T, 2] (m) per episode."""

    Ys: list[np.ndarray]
    Us: list[np.ndarray]


def collect(task: LayFlatTask, n: int, seed: int, action_noise: float, first: int = 0,
            redraw: bool = False) -> Episodes:
    """``n`` scripted episodes (see the module docstring), episode ``i`` seeded by ``SeedSequence([seed, first + i])``;
    ``redraw``: the same episodes with their action noise drawn from ``SeedSequence([seed, i, REDRAW_STREAM])``."""
    env = ClothLayFlatEnv(task=task)
    Ys, Us = [], []
    try:
        for i in range(first, first + n):
            rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
            offset = task.sample_goal_offset(rng)
            params = rng.uniform(SCRIPT_LOW, SCRIPT_HIGH)
            targets = knot_path(two_phase_knots(env, offset, *params), task.deadline_steps)
            env.reset(seed=int(rng.integers(2**31)), options={"goal_offset": offset})
            noise = np.random.default_rng(np.random.SeedSequence([seed, i, REDRAW_STREAM])) if redraw else rng
            meshes, ees = [env.sim.mesh.reshape(-1).copy()], [env.sim.ee_position.copy()]
            for target in targets:
                action = target - ees[-1][1:] + noise.normal(0.0, action_noise, size=2)
                env.step(action.astype(np.float32))
                meshes.append(env.sim.mesh.reshape(-1).copy())
                ees.append(env.sim.ee_position.copy())
            Ys.append(np.stack(meshes).astype(np.float64))
            Us.append(np.diff(np.stack(ees), axis=0)[:, 1:].astype(np.float64))
    finally:
        env.close()
    return Episodes(Ys, Us)


@dataclass(frozen=True)
class Score:
    """One candidate's held-out errors (m) per episode, over the episode and at its last step, and its fit's CPU s."""

    kind: str
    frame: str
    latent_dim: int
    episode_errors: list[float]
    final_errors: list[float]
    fit_cpu_s: float


def score(candidate: tuple[str, str, int], train: Episodes, test: Episodes, config: LayFlatModelConfig) -> Score:
    """Fit ``candidate`` on ``train`` and predict every ``test`` episode open loop."""
    kind, frame, d = candidate
    start = time.process_time()
    model = ClothModel(make_inner_model(kind, d, config.seed), frame=frame)
    model.fit(train.Ys, train.Us, **fit_options(kind, config.max_iter))
    cpu = time.process_time() - start
    episode, final = [], []
    for Y, U in zip(test.Ys, test.Us):
        pred = model.predict(U, ee0=model.held_edge_of(Y[0]))
        episode.append(float(mean_node_distance(Y, pred)))
        final.append(float(mean_node_distance(Y[-1:], pred[-1:])))
    return Score(kind, frame, d, episode, final, cpu)


@dataclass
class LayFlatModelResult:
    """The candidates' scores and ``spread`` (m): each held-out episode's laid-cloth shift under re-drawn noise."""

    config: LayFlatModelConfig
    scores: list[Score]
    wall: float
    spread: list[float] = field(default_factory=list)

    def steady(self, target: float) -> np.ndarray:
        """Indices of the held-out episodes whose spread is at most ``target`` (m)."""
        return np.flatnonzero(np.asarray(self.spread) <= target)


def spread(test: Episodes, redrawn: Episodes) -> list[float]:
    """Mean node distance (m) between each episode's last mesh and its re-drawn twin's."""
    return [float(mean_node_distance(a[-1:], b[-1:])) for a, b in zip(test.Ys, redrawn.Ys)]


def run(config: LayFlatModelConfig, progress: Callable[[str], None] | None = None) -> LayFlatModelResult:
    """Collect the episodes, then fit and score every candidate (see the module docstring)."""
    say = progress or (lambda _: None)
    start = time.perf_counter()
    train = collect(config.task, config.train_episodes, config.seed, config.action_noise)
    test = collect(config.task, config.test_episodes, config.seed, config.action_noise, first=config.train_episodes)
    redrawn = collect(config.task, config.test_episodes, config.seed, config.action_noise, first=config.train_episodes,
                      redraw=True)
    say(f"{config.train_episodes} + {config.test_episodes} (+ {config.test_episodes} re-drawn) episodes collected "
        f"({config.real_steps} real steps fitted)")
    scores = []
    for candidate in config.candidates:
        scores.append(score(candidate, train, test, config))
        say(line(scores[-1]))
    return LayFlatModelResult(config, scores, time.perf_counter() - start, spread(test, redrawn))


def row(s: Score, steady: np.ndarray | None = None) -> dict[str, Any]:
    """One candidate's figures; ``steady``: indices of the held-out episodes its steady-episode error averages."""
    episode, final = mean_ci(np.asarray(s.episode_errors)), mean_ci(np.asarray(s.final_errors))
    out = {"kind": s.kind, "frame": s.frame, "latent_dim": s.latent_dim, "episode_error_m": episode.mean,
           "episode_error_ci_m": episode.half_width, "final_error_m": final.mean, "final_error_ci_m": final.half_width,
           "worst_final_error_m": float(np.max(s.final_errors)), "fit_cpu_s": round(s.fit_cpu_s, 1)}
    if steady is not None:
        out["steady_final_error_m"] = float(np.mean(np.asarray(s.final_errors)[steady])) if len(steady) else float("nan")
    return out


def line(s: Score) -> str:
    r = row(s)
    return (f"{r['kind']} {r['frame']} d = {r['latent_dim']}: open-loop {r['episode_error_m']:.4f} m over the episode, "
            f"{r['final_error_m']:.4f} m at the end (worst {r['worst_final_error_m']:.4f}), fit {r['fit_cpu_s']:.0f} CPU s")


def report(result: LayFlatModelResult, command: str | None = None, target: float = TARGET_M) -> str:
    """Markdown: caption, one row per candidate, the true cloth's spread, the best one against the ``target``
    final error (m)."""
    config, task = result.config, result.config.task
    steady = result.steady(target)
    lines = [f"Produced by `{command}` ({result.wall / 60:.0f} min on one core).", ""] if command else []
    lines += [
        f"Open-loop error of cloth models on held-out lay-flat episodes: fitted on {config.train_episodes} true "
        f"episodes ({config.real_steps} real steps), tested on {config.test_episodes} others ({task.deadline_steps} "
        f"steps each; scripted swing-and-lay moves with {config.action_noise:g} m action noise, seed {config.seed}); mean "
        f"node distance (m), mean ± 95 % CI over the held-out episodes; steady: the {len(steady)} held-out episodes "
        f"whose laid cloth moves ≤ {target:g} m when their action noise is re-drawn", "",
        "| model | frame | d | over the episode | at the last step (laid) | worst last step | last step, steady episodes "
        "| fit (CPU s) |",
        "|---|---|---|---|---|---|---|---|"]
    for s in result.scores:
        r = row(s, steady)
        lines.append(f"| {r['kind']} | {r['frame']} | {r['latent_dim']} | {r['episode_error_m']:.4f} ± "
                     f"{r['episode_error_ci_m']:.4f} | {r['final_error_m']:.4f} ± {r['final_error_ci_m']:.4f} | "
                     f"{r['worst_final_error_m']:.4f} | {r['steady_final_error_m']:.4f} | {r['fit_cpu_s']:.0f} |")
    best = min(result.scores, key=lambda s: float(np.mean(s.final_errors)))
    b = row(best, steady)
    verdict = "met" if b["final_error_m"] <= target else "NOT met"
    spreads = np.asarray(result.spread)
    lines += ["", f"- the true cloth itself: re-drawing the {config.action_noise:g} m action noise moves the laid cloth by "
              f"{np.median(spreads):.4f} m (median over the held-out episodes; most {spreads.max():.4f} m); "
              f"{len(spreads) - len(steady)} of {len(spreads)} episodes move more than {target:g} m (a tipping point: "
              "the noise decides where the cloth lands)",
              f"- best at the last step: {b['kind']} {b['frame']} d = {b['latent_dim']}, {b['final_error_m']:.4f} m "
              f"(target ≤ {target:g} m from ≤ 1,000 real steps, {config.real_steps} used): {verdict}; on the steady "
              f"episodes {b['steady_final_error_m']:.4f} m"]
    return "\n".join(lines) + "\n"


def write(result: LayFlatModelResult, out_dir: Path, command: str | None = None,
          name: str = "lay_flat_model") -> list[Path]:
    """``name``.md (:func:`report`) and ``name``.csv (the rows), atomically."""
    paths = [Path(out_dir) / f"{name}.md", Path(out_dir) / f"{name}.csv"]
    with atomic_open(paths[0], "w") as fh:
        fh.write(report(result, command))
    atomic_write_csv(paths[1], [row(s, result.steady(TARGET_M)) for s in result.scores])
    return paths

