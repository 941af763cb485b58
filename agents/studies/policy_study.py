"""The policy study: policies trained inside the learned cloth model, judged on the true cloth: seeds,
ablations, baselines, a learning curve against real steps and adaptation to cloths the model was not fitted on.

For every training seed it collects true ``ClothDeadlineTransport-v1`` episodes (the paper's
oscillation law and noisy min-jerk moves, ``episodes`` of each: every real step the agents get),
fits ``ClothModel`` s (CGPDM, held-edge frame) and trains in them:

- ``LatentPolicy`` (:func:`agents.train_latent_policy`, the default recipe: per-step latent noise in
  a model of latent dimension ``agents.loop.mbrl.POLICY_LATENT_DIM``),
- the recipe in models of the other ``select_dims`` dimensions, and one of those policies chosen
  on ``select_episodes`` true episodes each (:func:`agents.loop.policy_selection.choose_on_true_episodes`; its row counts
  those real steps),
- the recipe with MBPO-style branches: ``branch_fraction`` of every training batch starts at the
  real (filtered) latent states of the min-jerk training episodes, with their goals (no extra real steps),
- its ablations: one noise draw per episode, the mean dynamics (no noise), a PCALinear model
  instead of the CGPDM, the paper's latent dimension d = 3,
- PPO in the batched surrogate, as measured before this recipe and with the shaped objective
  (deadline as termination, success bonus, per-episode noise),

then evaluates every row on the same ``goals`` seeded goals (never used in training) on the true
sim AND inside the model (the reality gap), beside the CEM MPC in the same model, the scripted
min-jerk move and a random policy. Rows give the mean over seeds and the per-seed values.
``curve`` adds success against real steps (fewer training episodes); ``sac_true`` model-free SAC on
the true sim per training seed (its curve to ``sac_true_steps``, its row on the same goals); ``sb3`` SAC
in the CGPDM surrogate and SAC/PPO in the PCALinear surrogate; ``adapt`` the recipe's policy on other
cloths (heavier, stiffer, less and more air drag, smaller) before and after K true episodes there (the
model refitted on them; a fresh recipe policy, or with ``adapt_mode="continue"`` the same policy trained
further).

    result = run_policy_study(PolicyStudyConfig(seeds=(0, 1, 2), goals=50, curve=True))
    print(report_policy_study(result))
    write_policy_study(result, Path("docs") / "policy_study")  # .md, .csv (and learning_curves.png)

Results are cached per (stage, seed) as JSON under ``out_dir`` (:func:`agents.studies.cache.cached`);
the seeds run through :func:`agents.studies.cache.map_seeds` (``backend`` "local" or "ray", ``workers``).
``scripts/policy_study.py`` is its command line.
"""

from __future__ import annotations

import csv
import functools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.loop.evaluation import HELD_OUT_SEED_OFFSET
from agents.loop.mbrl import POLICY_LATENT_DIM, MBRLConfig
from agents.studies.adaptation import ADAPT_SEED_OFFSET, CLOTH_VARIANTS
from agents.studies.cache import cached, check_backend, distinct_seeds, map_seeds
from cloth_gym.utils import atomic_open, atomic_write_csv, check_int

EVAL_SEED = HELD_OUT_SEED_OFFSET  # the goals of seed 0 + offset: every training seed here is evaluated on them
VARIANTS = CLOTH_VARIANTS  # the cloths of adapt: key -> (name in the tables, ClothConfig fields)
RECIPE = f"LatentPolicy (d = {POLICY_LATENT_DIM}, per-step latent noise)"
SEED_OFFSETS = 1_000_000
"""Room above every training seed for the offsets the study adds to it (``ADAPT_SEED_OFFSET``, ...)."""
OPTIONAL_STAGES = ("curve", "adapt", "sb3", "sac_true")
"""The stages beside ``"main"``, in the order they run (each a boolean field of the config)."""


@dataclass(frozen=True)
class PolicyStudyConfig:
    """Settings of :func:`run_policy_study` (one field per flag of ``scripts/policy_study.py``).

    ``cloth``: ClothConfig fields of the true cloth of the main stage and ``curve`` (not with ``adapt``,
    ``sb3`` or ``sac_true``); ``references``: the folder of compare_agents' ``compare_agents.csv`` and
    ``curves.json`` (docs/; None: no such rows or lines), read only on the default cloth; ``workers``
    and ``backend`` say where the seeds run, never what they compute (no part of the cached results)."""

    seeds: tuple[int, ...] = (0, 1, 2)
    goals: int = 50
    episodes: int = 8
    ppo_steps: int = 300_000
    policy_iterations: int | None = None
    select_dims: tuple[int, ...] = (4, 5, POLICY_LATENT_DIM)
    select_episodes: int = 10
    ablations: bool = True
    balanced_sides: bool = False
    branch_fraction: float = 0.25
    curve: bool = False
    adapt: bool = False
    sb3: bool = False
    sac_steps: int = 200_000
    sac_true: bool = False
    sac_true_steps: int = 100_000
    sac_true_eval_every: int = 10_000
    adapt_episodes: int = 8
    adapt_data: str = "new"
    adapt_variants: tuple[str, ...] = tuple(CLOTH_VARIANTS)
    adapt_source: str = "explore"
    adapt_branch: float = 0.0
    adapt_loop: int = 0
    adapt_mode: str = "fresh"
    cloth: dict[str, Any] = field(default_factory=dict)
    workers: int = 1
    backend: str = "local"
    out_dir: Path = Path("outputs") / "policy_study"
    references: Path | None = None

    def __post_init__(self) -> None:
        from cloth_gym.sim import ClothConfig

        object.__setattr__(self, "seeds", distinct_seeds(self.seeds))
        object.__setattr__(self, "workers", check_int(self.workers, "workers", minimum=1))
        object.__setattr__(self, "backend", check_backend(self.backend))
        object.__setattr__(self, "select_dims", tuple(self.select_dims))
        object.__setattr__(self, "adapt_variants", tuple(self.adapt_variants))
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        if len(set(self.select_dims)) != len(self.select_dims):
            raise ValueError(f"select_dims: each dimension at most once, got {self.select_dims}")
        for name, value, allowed in (("adapt_data", self.adapt_data, ("new", "all")),
                                     ("adapt_source", self.adapt_source, ("explore", "policy")),
                                     ("adapt_mode", self.adapt_mode, ("fresh", "continue"))):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
        unknown = [key for key in self.adapt_variants if key not in CLOTH_VARIANTS]
        if unknown:
            raise ValueError(f"adapt_variants: unknown cloths {unknown} (known: {list(CLOTH_VARIANTS)})")
        ClothConfig(**self.cloth)  # refuse an invalid cloth before any work
        clashing = [name for name in ("adapt", "sb3", "sac_true") if getattr(self, name)]
        if self.cloth and clashing:
            raise ValueError(f"cloth applies to the main stage and curve only; drop {', '.join(clashing)}")

    @property
    def stages(self) -> list[str]:
        """``"main"`` and the optional stages switched on, in the order they run."""
        return ["main"] + [stage for stage in OPTIONAL_STAGES if getattr(self, stage)]


CLOTH_RECORD = "cloth.json"
"""In ``out_dir``: the ``cloth`` fields its cached results were computed with."""


def check_out_dir_cloth(out_dir: Path, cloth: dict[str, Any]) -> None:
    """Record ``cloth`` in ``out_dir`` (first use) or refuse one that differs from the recorded one,
    so that cached results of one cloth are never reported as another's."""
    path = out_dir / CLOTH_RECORD
    recorded = json.loads(path.read_text()) if path.exists() else {}
    if recorded != cloth and (path.exists() or any(out_dir.glob("*_seed*.json"))):
        raise ValueError(f"{out_dir} holds results for the cloth {recorded or 'default'}, not {cloth or 'default'}: "
                         "use another --out-dir")
    if cloth and not path.exists():
        with atomic_open(path, "w") as handle:
            json.dump(cloth, handle, indent=1, sort_keys=True)


# ---------------------------------------------------------------------------------------- building blocks
def _task() -> Any:
    from cloth_gym import DeadlineTransportTask

    return DeadlineTransportTask()


def _collect(seed: int, n_each: int, cloth: dict[str, Any] | None = None, balanced: bool = False) -> Any:
    from agents.loop.mbrl import initial_episodes
    from cloth_gym import ClothDeadlineTransportEnv
    from cloth_gym.sim import ClothConfig

    env = ClothDeadlineTransportEnv(task=_task(), config=ClothConfig(**(cloth or {})))
    try:
        return initial_episodes(env, n_each, seed=seed, balanced_sides=balanced)
    finally:
        env.close()


def _policy_config(seed: int, config: PolicyStudyConfig, **overrides: Any) -> Any:
    from agents.control.latent_policy import LatentPolicyConfig

    if config.policy_iterations is not None:
        overrides.setdefault("iterations", config.policy_iterations)
    return LatentPolicyConfig(seed=seed, **overrides)


def _evaluate(policies: dict[str, Any], model: Any, config: PolicyStudyConfig, n_goals: int | None = None,
              cloth: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    from agents.loop.evaluation import evaluate_on_true_sim

    return evaluate_on_true_sim(policies, model, _task(), n_goals=n_goals or config.goals, seed=EVAL_SEED,
                                progress=False, in_surrogate=model is not None, cloth=cloth)


def _timed(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, float]:
    """``fn(*args, **kwargs)`` and the CPU seconds it took."""
    start = time.process_time()
    out = fn(*args, **kwargs)
    return out, time.process_time() - start



# ---------------------------------------------------------------------------------------- stages
def main_stage(seed: int, config: PolicyStudyConfig) -> dict[str, Any]:
    """The table's rows for one training seed (see the module docstring); saves the model and the
    recipe's policy (``seed{s}_model.pt`` / ``seed{s}_policy.pt``) for the adaptation stage."""
    from agents.control.latent_policy import train_latent_policy
    from agents.control.sb3 import SB3Policy, train_in_surrogate
    from agents.loop.mbrl import goal_directed_starts, mpc_agent
    from agents.loop.policy_selection import choose_on_true_episodes
    from agents.model.presets import fit_cloth_model

    task = _task()
    data = _collect(seed, config.episodes, config.cloth, balanced=config.balanced_sides)
    dims = sorted({3, POLICY_LATENT_DIM, *(config.select_dims if config.ablations else ())})
    fits = {d: _timed(fit_cloth_model, data.Ys, data.Us, latent_dim=d, seed=seed) for d in dims}
    model, fit_s = fits[POLICY_LATENT_DIM]
    pca = fit_cloth_model(data.Ys, data.Us, kind="pca", latent_dim=POLICY_LATENT_DIM, seed=seed) if config.ablations \
        else None
    policies: dict[str, Any] = {}
    train_cpu: dict[str, float] = {}
    real_steps: dict[str, int] = {}
    variants: dict[str, tuple[Any, dict[str, Any]]]  # name -> (the model it trains in, LatentPolicyConfig overrides)
    variants = {RECIPE: (model, {}),
                **({"ablation: one noise draw per episode": (model, {"noise_mode": "episode"}),
                    "ablation: mean dynamics (no noise)": (model, {"latent_noise": 0.0}),
                    "ablation: PCALinear model instead of the CGPDM": (pca, {})} if config.ablations else {}),
                **{dim_name(d): (fits[d][0], {}) for d in dims if d != POLICY_LATENT_DIM}}
    if config.branch_fraction > 0:
        variants[branch_name(config)] = (model, {"branch_fraction": config.branch_fraction})
    for name, (inner, overrides) in variants.items():
        starts = goal_directed_starts(inner, data, config.episodes, task) if overrides.get("branch_fraction") else None
        (policy, _), train_cpu[name] = _timed(train_latent_policy, inner, task,
                                              _policy_config(seed, config, **overrides), starts=starts)
        policies[name] = (policy, inner)
    model.save(config.out_dir / f"seed{seed}_model.pt")
    policies[RECIPE][0].save(config.out_dir / f"seed{seed}_policy.pt")
    chosen, scores = None, list[dict[str, Any]]()
    if config.ablations:
        candidates = [RECIPE if d == POLICY_LATENT_DIM else dim_name(d) for d in config.select_dims]
        chosen, scores = choose_on_true_episodes({name: policies[name] for name in candidates}, task,
                                                 n_episodes=config.select_episodes, seed=seed, cloth=config.cloth)
        selected = selected_name(config)
        policies[selected] = policies[chosen]
        train_cpu[selected] = sum(train_cpu[name] for name in candidates)
        real_steps[selected] = data.n_steps + sum(score["real_steps"] for score in scores)
    if config.ppo_steps:
        ppo = {"PPO as before (per-step noise, bootstrapped deadline)": {},
               "PPO, shaped (deadline terminates, success bonus 1, per-episode noise)":
                   {"noise": "episode", "bootstrap_deadline": False, "success_bonus": 1.0}}
        for name, options in ppo.items():
            agent, train_cpu[name] = _timed(train_in_surrogate, model, task, "ppo", config.ppo_steps,
                                            n_envs=512, seed=seed, **options)
            policies[name] = (SB3Policy(agent), model)
    policies["CEM MPC in the CGPDM (planning every step)"] = (mpc_agent(model, task, seed=seed), model)
    rows = []
    for name, (policy, inner) in policies.items():
        row = _evaluate({name: policy}, inner, config, cloth=config.cloth)[0]
        row["train_cpu_s"] = train_cpu.get(name, float("nan"))
        row["real_steps"] = real_steps.get(name, data.n_steps)
        rows.append(row)
    for row in _evaluate({"scripted min-jerk": "scripted", "random": "random"}, None, config, cloth=config.cloth):
        rows.append({**row, "real_steps": 0})
    selection = [{"candidate": score["controller"], "success": score["success"],
                  "selection_margin": score["selection_margin"]} for score in scores]
    return {"seed": seed, "real_steps": data.n_steps, "fit_cpu_s": fit_s, "rows": rows,
            "selection": selection, "chosen": chosen}


def dim_name(d: int) -> str:
    return f"ablation: latent dimension d = {d}" + (" (the paper's)" if d == 3 else "")


def branch_name(config: PolicyStudyConfig) -> str:
    return (f"LatentPolicy + branches: {config.branch_fraction:.0%} of each batch from the real states of the "
            f"{config.episodes} min-jerk episodes")


def selected_name(config: PolicyStudyConfig) -> str:
    dims = ", ".join(str(d) for d in config.select_dims)
    return f"LatentPolicy chosen on {config.select_episodes} true episodes among d = {dims}"


def curve_stage(seed: int, config: PolicyStudyConfig) -> dict[str, Any]:
    """The recipe's true-sim success against the real steps it was given."""
    from agents.control.latent_policy import train_latent_policy
    from agents.model.presets import fit_cloth_model

    points = []
    for n_each in sorted({1, 2, 4, config.episodes}):
        data = _collect(seed, n_each, config.cloth, balanced=config.balanced_sides)
        model = fit_cloth_model(data.Ys, data.Us, latent_dim=POLICY_LATENT_DIM, seed=seed)
        policy, _ = train_latent_policy(model, _task(), _policy_config(seed, config))
        row = _evaluate({RECIPE: policy}, model, config, cloth=config.cloth)[0]
        points.append({"real_steps": data.n_steps, "success": row["success"], "final_distance_m": row["final_distance_m"],
                       "final_speed_mps": row["final_speed_mps"], "surrogate_success": row["surrogate_success"]})
    return {"seed": seed, "points": points}


def adapt_stage(seed: int, config: PolicyStudyConfig) -> dict[str, Any]:
    """The nominal recipe policy on each cloth variant, before and after K true episodes there."""
    from agents.control.latent_policy import LatentPolicy, train_latent_policy
    from agents.loop.mbrl import goal_directed_starts
    from agents.model.cloth_model import ClothModel
    from agents.model.presets import fit_cloth_model

    task = _task()
    model = ClothModel.load(config.out_dir / f"seed{seed}_model.pt")  # written by main_stage
    policy = LatentPolicy.load(config.out_dir / f"seed{seed}_policy.pt")
    out = []
    for key in config.adapt_variants:
        name, cloth = VARIANTS[key]
        before = _evaluate({"before": policy}, model, config, cloth=cloth)[0]
        if config.adapt_loop:
            adapted, refit, fitted, log = _adapt_loop(seed, key, cloth, config)
            after = _evaluate({"after": adapted}, refit, config, cloth=cloth)[0]
            out.append({**_adapt_row(name, fitted, before, after, log[-1]["all_true_steps"]),
                        "loop_success": [row["success_rate"] for row in log]})
            continue
        if config.adapt_source == "policy":  # as many episodes as the exploratory source, all goal-directed
            new, n_oscillation = _policy_episodes(policy, model, seed + ADAPT_SEED_OFFSET, 2 * config.adapt_episodes,
                                                  cloth), 0
        else:
            new = _collect(seed + ADAPT_SEED_OFFSET, config.adapt_episodes, cloth, balanced=config.balanced_sides)
            n_oscillation = config.adapt_episodes
        fit_on = new
        if config.adapt_data == "all":
            fit_on = _collect(seed, config.episodes, balanced=config.balanced_sides)
            fit_on.extend(new)
        refit = fit_cloth_model(fit_on.Ys, fit_on.Us, latent_dim=POLICY_LATENT_DIM, seed=seed)
        starts = goal_directed_starts(refit, new, n_oscillation, task) if config.adapt_branch > 0 else None
        # continue: the nominal policy trained further (the refit's latent coordinates differ from the nominal model's)
        further = config.adapt_mode == "continue"
        adapted, _ = train_latent_policy(refit, task, _policy_config(seed, config, branch_fraction=config.adapt_branch,
                                                                     **({"iterations": 100} if further else {})),
                                         policy=policy.copy() if further else None, starts=starts)
        after = _evaluate({"after": adapted}, refit, config, cloth=cloth)[0]
        out.append(_adapt_row(name, new, before, after, new.n_steps))
    return {"seed": seed, "variants": out}


def _adapt_row(name: str, fitted: Any, before: dict[str, Any], after: dict[str, Any], all_steps: int) -> dict[str, Any]:
    return {"variant": name, "K": len(fitted.Us), "K_real_steps": fitted.n_steps, "all_true_steps": int(all_steps),
            "before": before["success"], "before_distance_m": before["final_distance_m"],
            "before_speed_mps": before["final_speed_mps"], "after": after["success"],
            "after_distance_m": after["final_distance_m"], "after_speed_mps": after["final_speed_mps"],
            "after_in_model": after.get("surrogate_success", float("nan"))}


def _adapt_loop(seed: int, key: str, cloth: dict[str, Any], config: PolicyStudyConfig
                ) -> tuple[Any, Any, Any, list[dict[str, Any]]]:
    """``--adapt-loop`` iterations of :func:`agents.run_mbrl` (policy route, d = POLICY_LATENT_DIM) on
    ``cloth``, checkpointed under ``out_dir``: its last policy and model, the episodes that model was
    fitted on, and the loop's log."""
    from agents.loop.mbrl import CHECKPOINT, checkpoint_policy, load_checkpoint, run_mbrl
    from agents.loop.rollouts import EpisodeBatch

    loop = MBRLConfig(iterations=config.adapt_loop, initial_episodes=config.adapt_episodes, agent="policy",
                      latent_dim=POLICY_LATENT_DIM, seed=seed + ADAPT_SEED_OFFSET, cloth=cloth,
                      policy={} if config.policy_iterations is None else {"iterations": config.policy_iterations})
    folder = config.out_dir / f"adapt_loop_{key}_seed{seed}"
    run_mbrl(loop, folder, resume=(folder / CHECKPOINT).exists(), progress=False)
    _, log, data, model = load_checkpoint(folder)
    n_fit = log[-1]["n_fit_episodes"]
    return checkpoint_policy(folder), model, EpisodeBatch(Ys=data.Ys[:n_fit], Us=data.Us[:n_fit]), log


def _policy_episodes(policy: Any, model: Any, seed: int, n: int, cloth: dict[str, Any]) -> Any:
    """``n`` episodes of ``policy`` (through the filter of ``model``) with the MBRL loop's exploration
    noise on the true env with ``cloth``, to the goals of the loop's first collection of ``seed``."""
    from agents.common import seeding
    from agents.control.wrappers import LatentObservationWrapper
    from agents.loop.mbrl import MBRLConfig
    from agents.loop.rollouts import run_episodes
    from cloth_gym import ClothDeadlineTransportEnv
    from cloth_gym.sim import ClothConfig

    env = LatentObservationWrapper(ClothDeadlineTransportEnv(task=_task(), config=ClothConfig(**cloth)), model)
    try:
        return run_episodes(env, policy, seeding.collection_episode_seeds(seed, 0, n),
                            action_noise=MBRLConfig.action_noise, noise_seed=seeding.collection_noise_seed(seed, 0))
    finally:
        env.close()


def sb3_stage(seed: int, config: PolicyStudyConfig) -> dict[str, Any]:
    """SAC in the seed's CGPDM (saved by main_stage), SAC and PPO in a PCALinear model of the same data,
    each in the batched surrogate with per-step noise, judged like the main rows."""
    from agents.control.sb3 import SB3Policy, train_in_surrogate
    from agents.model.cloth_model import ClothModel
    from agents.model.presets import fit_cloth_model

    task = _task()
    data = _collect(seed, config.episodes, balanced=config.balanced_sides)
    model = ClothModel.load(config.out_dir / f"seed{seed}_model.pt")  # written by main_stage
    pca = fit_cloth_model(data.Ys, data.Us, kind="pca", latent_dim=POLICY_LATENT_DIM, seed=seed)
    agents = {f"SAC in the CGPDM surrogate ({config.sac_steps} steps)": (model, "sac", config.sac_steps, 256),
              f"SAC in the PCALinear surrogate ({config.sac_steps} steps)": (pca, "sac", config.sac_steps, 256),
              f"PPO in the PCALinear surrogate ({config.ppo_steps} steps)": (pca, "ppo", config.ppo_steps, 512)}
    rows = []
    for name, (inner, algo, steps, n_envs) in agents.items():
        if steps == 0:
            continue
        agent, cpu = _timed(train_in_surrogate, inner, task, algo, steps, n_envs=n_envs, seed=seed)
        row = _evaluate({name: SB3Policy(agent)}, inner, config)[0]
        rows.append({**row, "train_cpu_s": cpu, "real_steps": data.n_steps})
    return {"seed": seed, "real_steps": data.n_steps, "rows": rows}


SAC_TRUE_HYPERPARAMETERS = {"batch_size": 256, "train_freq": 2}  # as docs/compare_agents.md's SAC
SAC_CURVE_GOALS = 10


def sac_true_stage(seed: int, config: PolicyStudyConfig) -> dict[str, Any]:
    """Model-free SAC on the true sim (seed ``seed``), its learning curve on the first
    ``SAC_CURVE_GOALS`` evaluation goals (at most ``--goals``) and its row on all of them."""
    from agents.control.sb3 import SB3Policy, train_on_true_sim
    from agents.loop.evaluation import OnRawEnv

    points: list[dict[str, Any]] = []
    curve_goals = min(SAC_CURVE_GOALS, config.goals)

    def on_curve(agent: Any, steps: int) -> None:
        row = _evaluate({"curve": OnRawEnv(SB3Policy(agent))}, None, config, n_goals=curve_goals)[0]
        points.append({"real_steps": steps, "success": row["success"], "final_distance_m": row["final_distance_m"]})

    agent, cpu = _timed(train_on_true_sim, _task(), "sac", config.sac_true_steps, seed=seed,
                        eval_every=config.sac_true_eval_every, eval_fn=on_curve, **SAC_TRUE_HYPERPARAMETERS)
    name = f"SAC on the true sim ({config.sac_true_steps} real steps)"
    row = _evaluate({name: OnRawEnv(SB3Policy(agent))}, None, config)[0]
    return {"seed": seed, "rows": [{**row, "train_cpu_s": cpu, "real_steps": config.sac_true_steps}], "points": points,
            "curve_goals": curve_goals}


STAGES = {"main": main_stage, "curve": curve_stage, "adapt": adapt_stage, "sb3": sb3_stage, "sac_true": sac_true_stage}


# ---------------------------------------------------------------------------------------- reports
HEADLINE = (RECIPE, "ablation: latent dimension d = 3 (the paper's)", "ablation: mean dynamics (no noise)",
            "PPO as before (per-step noise, bootstrapped deadline)", "CEM MPC in the CGPDM (planning every step)",
            "scripted min-jerk", "random")


def table(results: list[dict[str, Any]], sac: dict[str, Any] | None, only: tuple[str, ...] | None = None
          ) -> tuple[str, list[dict[str, Any]]]:
    """Markdown and CSV rows (the controllers in ``only``, default all): mean over seeds, the spread,
    the reality gap, cost."""
    names = [row["controller"] for row in results[0]["rows"] if only is None or row["controller"] in only]
    seeds = [r["seed"] for r in results]
    lines = ["| controller | true-sim success, mean over seeds ± 95 % CI (min–max) | per seed | final distance (m) | "
             "final speed (m/s) | in the model: success / speed (m/s) | real steps | training CPU (s) |",
             "|---|---|---|---|---|---|---|---|"]
    out = []
    for name in names:
        rows = [next(row for row in r["rows"] if row["controller"] == name) for r in results]
        success = np.array([row["success"] for row in rows])
        dist = np.mean([row["final_distance_m"] for row in rows])
        speed = np.mean([row["final_speed_mps"] for row in rows])
        s_success = np.mean([row.get("surrogate_success", np.nan) for row in rows])
        s_speed = np.mean([row.get("surrogate_final_speed_mps", np.nan) for row in rows])
        cpu = np.mean([row.get("train_cpu_s", np.nan) for row in rows])
        steps = int(np.mean([row.get("real_steps", results[0]["real_steps"]) for row in rows]))
        gap = "–" if np.isnan(s_success) else f"{s_success:.2f} / {s_speed:.3f}"
        ci = _pooled_ci(rows)
        lines.append(f"| {name} | **{success.mean():.2f}** ± {ci:.2f} ({success.min():.2f}–{success.max():.2f}) | "
                     f"{' / '.join(f'{v:.2f}' for v in success)} | {dist:.3f} | {speed:.3f} | {gap} | {steps} | "
                     f"{'–' if np.isnan(cpu) else f'{cpu:.0f}'} |")
        out.append({"controller": name, "success_mean": success.mean(), "success_ci95": ci, "success_min": success.min(),
                    "success_max": success.max(), **{f"success_seed{s}": v for s, v in zip(seeds, success)},
                    "final_distance_m": dist, "final_speed_mps": speed, "surrogate_success": s_success,
                    "surrogate_final_speed_mps": s_speed, "real_steps": steps, "train_cpu_s": cpu})
    if sac is not None:
        lines.append(f"| SAC on the true sim (docs/compare_agents.csv: one run, the first {sac['episodes']} goals of "
                     f"evaluation seed {EVAL_SEED}) | "
                     f"{float(sac['success']):.2f} | – | {float(sac['final_distance_m']):.3f} | "
                     f"{float(sac['final_speed_mps']):.3f} | – | {sac['real_steps']} | – |")
    return "\n".join(lines) + "\n", out


def _pooled_ci(rows: list[dict[str, Any]]) -> float:
    """Half width of the Student-t 95 % interval of the success rate over every episode of every seed."""
    from agents.loop.stats import mean_ci

    outcomes = [np.arange(int(row["episodes"])) < round(row["success"] * int(row["episodes"])) for row in rows]
    return mean_ci(np.concatenate(outcomes).astype(float)).half_width


def sac_row(references: Path | None) -> dict[str, Any] | None:
    """The row of SAC on the true sim in ``references/compare_agents.csv`` (None: no such file or folder)."""
    path = references / "compare_agents.csv" if references is not None else None
    if path is None or not path.exists():
        return None
    with path.open() as handle:
        for row in csv.DictReader(handle):
            if row["controller"].startswith("SAC on the true sim"):
                steps = row["controller"].split("(")[-1].split(" real")[0]
                return {**row, "real_steps": steps}
    return None


def plot_curve(curves: list[dict[str, Any]], path: Path, sac_true: list[dict[str, Any]] | None = None,
               references: Path | None = None) -> Path:
    """The recipe's success against real steps (mean and min–max over seeds), beside SAC on the true sim
    (``sac_true``: its runs of the same seeds; else docs/curves.json's one run) and the MPC loop
    (``references/curves.json``: docs/curves.json, on the default cloth; None: not shown)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    steps = [p["real_steps"] for p in curves[0]["points"]]
    success = np.array([[p["success"] for p in c["points"]] for c in curves])
    ax.plot(steps, success.mean(0), "o-", color="C0", label=f"{RECIPE}, mean of {len(curves)} seeds")
    ax.fill_between(steps, success.min(0), success.max(0), color="C0", alpha=0.2, label="min–max over seeds")
    others = references / "curves.json" if references is not None else None  # by scripts/compare_agents.py
    if others is not None and others.exists():  # (one seed, 10 goals)
        curves_json = json.loads(others.read_text())
        keys = [("model-based (CGPDM + CEM MPC)", "^:", "C2")]
        if sac_true is None:  # else SAC's own runs below
            keys.insert(0, ("SAC on the true sim", "s--", "C3"))
        for key, style, color in keys:
            points = curves_json.get(key, [])
            if points:
                ax.plot([p["real_steps"] for p in points], [p["success_rate"] for p in points], style, color=color,
                        label=f"{key} (docs/curves.json: one seed, 10 goals)")
    if sac_true:
        sac_steps = [p["real_steps"] for p in sac_true[0]["points"]]
        sac_success = np.array([[p["success"] for p in run["points"]] for run in sac_true])
        ax.plot(sac_steps, sac_success.mean(0), "s--", color="C3",
                label=f"SAC on the true sim, mean of {len(sac_true)} seeds "
                      f"({sac_true[0].get('curve_goals', SAC_CURVE_GOALS)} goals)")  # stages cached before the key: 10
        ax.fill_between(sac_steps, sac_success.min(0), sac_success.max(0), color="C3", alpha=0.15)
    ax.set_xscale("log")
    ax.set_xlabel("real (true-sim) steps used for training")
    ax.set_ylabel("true-sim success rate")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title("ClothDeadlineTransport-v1: success on held-out goals vs real steps")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=110)
    plt.close(fig)
    return path


def adapt_table(adapts: list[dict[str, Any]]) -> str:
    """The adaptation rows; with ``--adapt-loop``, a last column of the loop's own success on its
    evaluation goals per iteration (per seed, seeds apart by ·)."""
    looped = "loop_success" in adapts[0]["variants"][0]
    lines = ["| cloth | K new-cloth episodes fitted on (real steps) | all true steps on the new cloth | "
             "success before, mean (per seed) | after | after, in its model | final speed before → after (m/s) |"
             + (f" the loop's success on its {MBRLConfig.eval_goals} goals by iteration |" if looped else ""),
             "|---|---|---|---|---|---|---|" + ("---|" if looped else "")]
    for i, variant in enumerate(adapts[0]["variants"]):
        runs = [a["variants"][i] for a in adapts]
        before, after = np.array([r["before"] for r in runs]), np.array([r["after"] for r in runs])
        steps = " / ".join(sorted({f"{r['K']} ({r['K_real_steps']})" for r in runs}))
        all_steps = " / ".join(sorted({str(r.get("all_true_steps", r["K_real_steps"])) for r in runs}))
        in_model = np.mean([r.get("after_in_model", np.nan) for r in runs])
        loop = " · ".join(" / ".join(f"{v:.1f}" for v in r["loop_success"]) for r in runs if "loop_success" in r)
        lines.append(f"| {variant['variant']} | {steps} | {all_steps} | {before.mean():.2f} "
                     f"({' / '.join(f'{v:.2f}' for v in before)}) | **{after.mean():.2f}** "
                     f"({' / '.join(f'{v:.2f}' for v in after)}) | {'–' if np.isnan(in_model) else f'{in_model:.2f}'} | "
                     f"{np.mean([r['before_speed_mps'] for r in runs]):.3f} → "
                     f"{np.mean([r['after_speed_mps'] for r in runs]):.3f} |" + (f" {loop} |" if looped else ""))
    return "\n".join(lines) + "\n"


def seed_stages(seed: int, config: PolicyStudyConfig) -> dict[str, Any]:
    """The stages of one seed in order (adaptation reuses the main stage's model and policy), each
    cached as ``out_dir/<stage>_seed<seed>.json``: ``{stage: result}``."""
    import torch

    torch.set_num_threads(1)
    return {stage: cached(config.out_dir, stage, seed, functools.partial(STAGES[stage], seed, config))
            for stage in config.stages}


# ---------------------------------------------------------------------------------------- the study
@dataclass
class PolicyStudyResult:
    """Per stage (``config.stages``) the per-seed results, in ``config.seeds`` order."""

    config: PolicyStudyConfig
    by_stage: dict[str, list[dict[str, Any]]]


def run_policy_study(config: PolicyStudyConfig) -> PolicyStudyResult:
    """Every stage of every seed (cached under ``config.out_dir``, whose cloth record must match ``config.cloth``)."""
    config.out_dir.mkdir(parents=True, exist_ok=True)
    check_out_dir_cloth(config.out_dir, config.cloth)
    per_seed = map_seeds(seed_stages, config.seeds, config, config.workers, backend=config.backend)
    return PolicyStudyResult(config, {stage: [results[stage] for results in per_seed] for stage in config.stages})


def _main_rows(result: PolicyStudyResult) -> tuple[list[dict[str, Any]], dict[str, Any] | None, tuple[str, ...]]:
    """The main table's per-seed results (with SAC on the true sim's own rows), the docs' SAC row and the headline rows."""
    config, by_stage = result.config, result.by_stage
    main_rows = by_stage["main"]
    references = None if config.cloth else config.references  # compare_agents' runs in docs/ are on the default cloth
    sac = sac_row(references)
    if "sac_true" in by_stage:  # SAC's own seeds on the same goals replace docs/compare_agents.csv's one run
        main_rows = [{**r, "rows": r["rows"] + t["rows"]} for r, t in zip(main_rows, by_stage["sac_true"])]
        sac = None
    shown = HEADLINE + tuple(row["controller"] for t in by_stage.get("sac_true", [])[:1] for row in t["rows"])
    return main_rows, sac, shown


def policy_study_rows(result: PolicyStudyResult) -> list[dict[str, Any]]:
    """The CSV rows: one per controller of the main table (mean, spread, per seed, reality gap, cost)."""
    main_rows, sac, _ = _main_rows(result)
    return table(main_rows, sac)[1]


def report_policy_study(result: PolicyStudyResult) -> str:
    """The Markdown report: the headline, every row, and the curve, adaptation and SB3 sections when run."""
    config, by_stage = result.config, result.by_stage
    main_rows, sac, shown = _main_rows(result)
    md, _ = table(main_rows, sac)
    headline, _ = table(main_rows, sac, shown)
    on_cloth = (" on the cloth `ClothConfig(" + ", ".join(f"{k}={v!r}" for k, v in sorted(config.cloth.items())) + ")`"
                if config.cloth else "")
    caption = (f"Deadline transport (`ClothDeadlineTransport-v1`{on_cloth}), {config.goals} seeded goals never used in "
               f"training (evaluation seed {EVAL_SEED}), training seeds {list(config.seeds)}; every agent in the same "
               f"seed's model, fitted on {by_stage['main'][0]['real_steps']} real steps ({config.episodes} oscillation + "
               f"{config.episodes} noisy min-jerk episodes"
               + (", their goals alternating between the two sides" if config.balanced_sides else "")
               + "). \"In the model\": the same policy on the same goals inside "
               "the learned model (mean dynamics).\n")
    report = ["## Headline\n", caption, headline, "\n## Every row: the recipe, its ablations, PPO, baselines\n",
              caption, md]
    if "curve" in by_stage:
        report += ["\n## Success against real steps\n", "The recipe trained on fewer true episodes:\n",
                   "| real steps | " + " | ".join(f"seed {c['seed']}" for c in by_stage["curve"]) + " | mean |",
                   "|---|" + "---|" * (len(by_stage["curve"]) + 1)]
        for i, point in enumerate(by_stage["curve"][0]["points"]):
            values = [c["points"][i]["success"] for c in by_stage["curve"]]
            report.append(f"| {point['real_steps']} | " + " | ".join(f"{v:.2f}" for v in values)
                          + f" | {np.mean(values):.2f} |")
        report.append("")
    if "adapt" in by_stage and config.adapt_loop:
        report += ["\n## Adaptation to another cloth\n",
                   "The recipe's policy trained on the default cloth, on a cloth its model was not fitted on, before "
                   f"and after {config.adapt_loop} iterations of the model-based loop there (`agents.run_mbrl`, policy "
                   f"route, d = {POLICY_LATENT_DIM}, `MBRLConfig.cloth`): {config.adapt_episodes} oscillation-law and "
                   f"{config.adapt_episodes} noisy min-jerk episodes, a refit and a fresh recipe policy, then per "
                   f"iteration {MBRLConfig.episodes_per_iter} noisy episodes of the current policy, a refit on all of "
                   "them and the same policy trained further. K counts the episodes the last model was fitted on; all "
                   f"true steps add the loop's {MBRLConfig.eval_goals}-goal evaluations (not fitted on) and its last "
                   "collection:\n", adapt_table(by_stage["adapt"])]
    elif "adapt" in by_stage:
        report += ["\n## Adaptation to another cloth\n",
                   "The recipe's policy trained on the default cloth, on a cloth its model was not "
                   "fitted on, before and after K true episodes there ("
                   + ("the nominal policy with exploration noise" if config.adapt_source == "policy"
                      else "oscillation-law and noisy min-jerk moves") + "; the model refitted on them "
                   + ("and the nominal episodes" if config.adapt_data == "all" else "alone") + ", then "
                   + ("the same policy trained 100 iterations further" if config.adapt_mode == "continue"
                      else "a fresh recipe policy trained in it")
                   + (f", {config.adapt_branch:.0%} of each batch branched from the real states of the new "
                      "goal-directed episodes" if config.adapt_branch > 0 else "") + "):\n",
                   adapt_table(by_stage["adapt"])]
    if "sb3" in by_stage:
        sb3_md, _ = table(by_stage["sb3"], None)
        report += ["\n## SB3 agents in the surrogates\n",
                   "Off-policy SAC and on-policy PPO trained in the batched surrogate (`VecCGPDMSurrogate`, per-step "
                   "latent noise, actions in [−1, 1]) of the same seed's CGPDM or of a PCALinear model of the same "
                   "data, judged like the rows above:\n", sb3_md]
    return "\n".join(report)


def write_policy_study(result: PolicyStudyResult, stem: str | Path, text: str | None = None) -> list[Path]:
    """``<stem>.md`` (``text``, default :func:`report_policy_study`), ``<stem>.csv`` and, with the curve
    stage, ``learning_curves.png`` beside them: the paths written."""
    stem = Path(stem)
    md, csv_path = stem.parent / f"{stem.name}.md", stem.parent / f"{stem.name}.csv"
    rows = policy_study_rows(result)
    with atomic_open(md, "w") as handle:
        handle.write(report_policy_study(result) if text is None else text)
    atomic_write_csv(csv_path, rows)
    written = [md, csv_path]
    if "curve" in result.by_stage:
        references = None if result.config.cloth else result.config.references
        written.append(plot_curve(result.by_stage["curve"], stem.parent / "learning_curves.png",
                                  result.by_stage.get("sac_true"), references))
    return written
