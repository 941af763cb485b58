"""Adaptation to another cloth, beside its from-scratch ceiling: which cloths are harder tasks, which failed adaptations.

For each cloth variant (:data:`CLOTH_VARIANTS`) and each training seed, the checked recipe
(:func:`agents.run_recipe`) runs twice on that cloth, judged on the same ``goals`` seeded goals of
that cloth:

* **adapted**: the budget of an adaptation, ``adapted`` recipe settings (default 8 + 8 true episodes,
  4 check episodes per candidate and at most one refit on them: 400 real steps, 480 with the refit);
* **ceiling**: the recipe from scratch with a generous budget, ``ceiling`` settings (default
  16 + 16 episodes, 10 check episodes and the recipe's refits: 840 real steps without a refit).

The report puts them side by side with their ratio: a variant whose ceiling is low is a harder task
on that cloth; a ratio well below 1 is a failed adaptation. The nominal policy is not reused: on a
cloth its model was not fitted on, the recipe refits and retrains, and its self-checks catch and
repair a bad refit as on the default cloth. Each (variant, budget) is an :mod:`agents.studies.every_seed`
study cached under ``out_dir/<variant>/<budget>``.

    result = run_adaptation(AdaptationConfig(seeds=(0, 1, 2), variants=("half-drag",)))
    print(report_adaptation(result))
    write_adaptation(result, Path("docs/adaptation"))  # docs/adaptation.md

The command line is ``scripts/policy_study.py --checked --adapt``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.common.seeding import HELD_OUT_SEED_OFFSET
from agents.loop.recipe import RecipeConfig
from agents.studies.every_seed import EverySeedConfig, EverySeedResult, run_every_seed, summary
from cloth_gym.tasks import DeadlineTransportTask
from cloth_gym.utils import atomic_open, check_int

CLOTH_VARIANTS: dict[str, tuple[str, dict[str, float]]] = {
    "heavier": ("heavier (mass 0.45 kg, +50 %)", {"mass": 0.45}),
    "stiffer": ("stiffer (bending 300 N/m, ×1.5)", {"bending_stiffness": 300.0}),
    "less-drag": ("less air drag (5 s⁻¹, −33 %)", {"air_drag": 5.0}),
    "more-drag-12": ("more air drag (12 s⁻¹, ×1.6)", {"air_drag": 12.0}),
    "more-drag-15": ("more air drag (15 s⁻¹, ×2)", {"air_drag": 15.0}),
    "half-drag": ("half the air drag (3.75 s⁻¹, ×0.5)", {"air_drag": 3.75}),
    "smaller": ("smaller (side 0.8 m, −20 %)", {"side_length": 0.8}),
}
"""The cloths adapted to: key -> (name in the tables, :class:`cloth_gym.sim.ClothConfig` fields)."""

ADAPT_SEED_OFFSET = 500
"""Training seeds on a new cloth are ``seed + ADAPT_SEED_OFFSET``: apart from the nominal runs' seeds."""

BUDGETS = ("adapted", "ceiling")


@dataclass(frozen=True)
class AdaptationConfig:
    """Settings of :func:`run_adaptation` (see the module docstring); ``seeds`` are nominal training
    seeds (the runs use ``seed + ADAPT_SEED_OFFSET``)."""

    seeds: tuple[int, ...] = (0, 1, 2)
    variants: tuple[str, ...] = ("half-drag", "smaller", "less-drag")
    goals: int = 50
    eval_seed: int = HELD_OUT_SEED_OFFSET
    adapted: dict[str, Any] = field(default_factory=lambda: {"episodes": 8, "check_episodes": 4, "confirm_episodes": 0,
                                                                         "refits": 1})
    ceiling: dict[str, Any] = field(default_factory=lambda: {"episodes": 16, "check_episodes": 10})
    workers: int = 1
    out_dir: Path = Path("outputs") / "adaptation"

    def __post_init__(self) -> None:
        unknown = [v for v in self.variants if v not in CLOTH_VARIANTS]
        if not self.variants or unknown:
            raise ValueError(f"variants must be keys of CLOTH_VARIANTS {sorted(CLOTH_VARIANTS)}, got {self.variants!r}")
        object.__setattr__(self, "variants", tuple(self.variants))
        object.__setattr__(self, "workers", check_int(self.workers, "workers", minimum=1))
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        for budget in BUDGETS:
            settings = getattr(self, budget)
            if not isinstance(settings, dict) or "cloth" in settings:
                raise ValueError(f"{budget} must be a dict of RecipeConfig fields without 'cloth', got {settings!r}")
        for variant in self.variants:
            for budget in BUDGETS:
                self.study(variant, budget)  # refuse bad settings before any real step

    def study(self, variant: str, budget: str) -> EverySeedConfig:
        """The every-seed study of ``variant`` with the ``budget`` settings."""
        recipe = {**getattr(self, budget), "cloth": dict(CLOTH_VARIANTS[variant][1])}
        return EverySeedConfig(seeds=tuple(s + ADAPT_SEED_OFFSET for s in self.seeds), goals=self.goals,
                               eval_seed=self.eval_seed, recipe=recipe, workers=self.workers,
                               out_dir=self.out_dir / variant / budget)


@dataclass
class AdaptationResult:
    config: AdaptationConfig
    studies: dict[str, dict[str, EverySeedResult]]  # variant -> budget -> study


def run_adaptation(config: AdaptationConfig) -> AdaptationResult:
    """Both budgets on every variant (cached)."""
    return AdaptationResult(config, {variant: {budget: run_every_seed(config.study(variant, budget))
                                               for budget in BUDGETS} for variant in config.variants})


def report_adaptation(result: AdaptationResult) -> str:
    """The Markdown table: per variant the ceiling and the adapted success (mean and per seed), their ratio,
    real steps and verdicts."""
    config = result.config
    lines = ["## Adaptation beside the from-scratch ceiling", "",
             f"The checked recipe on each cloth, training seeds {', '.join(str(s + ADAPT_SEED_OFFSET) for s in config.seeds)}, "
             f"{config.goals} seeded goals of that cloth (evaluation seed {config.eval_seed}). Adapted: "
             f"{_budget(config.adapted)}; ceiling: {_budget(config.ceiling)}. Ratio: adapted mean / ceiling mean.", "",
             "| cloth | ceiling: success (per seed) | ceiling real steps | adapted: success (per seed) | adapted real "
             "steps: mean / most | adapted / ceiling | adapted verdicts |", "|---|---|---|---|---|---|---|"]
    for variant in config.variants:
        adapted, ceiling = (result.studies[variant][b] for b in BUDGETS)
        c, a = summary(ceiling), summary(adapted)
        ratio = a["mean"] / c["mean"] if c["mean"] > 0 else float("nan")
        verdicts = " / ".join(row["status"] for row in adapted.rows)
        lines.append(f"| {CLOTH_VARIANTS[variant][0]} | {c['mean']:.2f} ({_per_seed(ceiling)}) | "
                     f"{c['mean_real_steps']:.0f} | **{a['mean']:.2f}** ({_per_seed(adapted)}) | "
                     f"{a['mean_real_steps']:.0f} / {a['max_real_steps']} | {ratio:.2f} | {verdicts} |")
    return "\n".join(lines + [""])


def _per_seed(study: EverySeedResult) -> str:
    return " / ".join(f"{row['final_success']:.2f}" for row in study.rows)


def _budget(settings: dict[str, Any]) -> str:
    defaults = RecipeConfig()
    episodes = settings.get("episodes", defaults.episodes)
    checks = settings.get("check_episodes", defaults.check_episodes)
    confirm = settings.get("confirm_episodes", defaults.confirm_episodes)
    refits = settings.get("refits", defaults.refits)
    steps = DeadlineTransportTask().episode_steps
    confirmation = f", {confirm} more where they pass with a thin margin" if confirm else ""
    return (f"{episodes} + {episodes} true episodes ({2 * episodes * steps} real steps), {checks} check episodes "
            f"per candidate that reaches them ({checks * steps} steps each){confirmation} and at most {refits} "
            f"refit{'s' if refits != 1 else ''} on them after a failed check on the cloth")


def write_adaptation(result: AdaptationResult, stem: str | Path) -> Path:
    """``STEM.md`` (``.md`` appended to the name): the table of :func:`report_adaptation`, written atomically;
    its path."""
    stem = Path(stem)
    path = stem.with_name(stem.name + ".md")
    with atomic_open(path, "w") as handle:
        handle.write(report_adaptation(result))
    return path
