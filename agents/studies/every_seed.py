"""Every seed: the checked recipe (:func:`agents.run_recipe`) on each training seed, judged on the true cloth.

For each seed the study runs the recipe with its self-checks and repairs, then evaluates the policy
it returns on ``goals`` seeded goals that no training or check episode used (evaluation seed
``eval_seed``), on the true sim and inside its model; where a repair replaced the first candidate,
the first candidate's policy (what the recipe without checks would have shipped) is evaluated on the
same goals beside it. The report gives every seed's row — verdict, latent dimension, real steps
(fitting, checking, repairs), success — and the summary a user needs: mean, worst seed, how many
seeds the checks flagged, repaired or failed, and whether every seed that scores below 0.5 was flagged.

    result = run_every_seed(EverySeedConfig(seeds=tuple(range(20)), out_dir="outputs/every_seed"))
    print(report_every_seed(result))

Results are cached per seed (:mod:`agents.studies.cache`, stage ``"checked"``): a rerun reads them.
"""

from __future__ import annotations

import csv
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.common.seeding import HELD_OUT_SEED_OFFSET
from agents.loop.checks import CHECK_NAMES
from agents.loop.evaluation import evaluate_on_true_sim
from agents.loop.recipe import RecipeConfig, run_recipe
from agents.loop.stats import mean_ci
from agents.studies.cache import cached, distinct_seeds, map_seeds
from cloth_gym.tasks import DeadlineTransportTask
from cloth_gym.utils import atomic_open, check_int

STAGE = "checked"
WORST_TARGET = 0.85
"""The seed-level success the issue's target names (a seed below it is shown in bold)."""
UNTRUSTED = 0.5
"""A final policy below this success on the true sim must have been flagged by a self-check."""


@dataclass(frozen=True)
class EverySeedConfig:
    """Settings of :func:`run_every_seed`: training ``seeds``, evaluation ``goals`` of ``eval_seed``
    (:func:`agents.loop.evaluation.eval_goals`), ``recipe`` (:class:`RecipeConfig` fields but ``seed``),
    ``workers`` processes, the cache folder ``out_dir``."""

    seeds: tuple[int, ...] = tuple(range(20))
    goals: int = 50
    eval_seed: int = HELD_OUT_SEED_OFFSET
    recipe: dict[str, Any] = field(default_factory=dict)
    workers: int = 1
    out_dir: Path = Path("outputs") / "every_seed"

    def __post_init__(self) -> None:
        object.__setattr__(self, "seeds", distinct_seeds(self.seeds))
        object.__setattr__(self, "goals", check_int(self.goals, "goals", minimum=1))
        object.__setattr__(self, "eval_seed", check_int(self.eval_seed, "eval_seed", minimum=0))
        object.__setattr__(self, "workers", check_int(self.workers, "workers", minimum=1))
        if not isinstance(self.recipe, dict) or "seed" in self.recipe:
            raise ValueError(f"recipe must be a dict of RecipeConfig fields without 'seed', got {self.recipe!r}")
        self.recipe_config(0)  # refuse bad recipe settings before any real step
        object.__setattr__(self, "out_dir", Path(self.out_dir))

    def recipe_config(self, seed: int) -> RecipeConfig:
        return RecipeConfig(**self.recipe, seed=seed)


@dataclass
class EverySeedResult:
    """Per seed (in ``config.seeds`` order) the cached row of :func:`seed_row`."""

    config: EverySeedConfig
    rows: list[dict[str, Any]]


def seed_row(seed: int, config: EverySeedConfig) -> dict[str, Any]:
    """One seed: the recipe's summary (verdict, attempts, real steps) and the evaluation of its policy
    (``final_*``) and, when a repair replaced it, of the first candidate's policy (``first_*``)."""

    def compute() -> dict[str, Any]:
        task = DeadlineTransportTask()
        result = run_recipe(config.recipe_config(seed), task=task)
        row: dict[str, Any] = {"seed": seed, **result.summary(),
                               "latent_dim": result.attempts[result.chosen].latent_dim}
        final = _evaluate(result.policy, result.model, task, config)
        row.update({f"final_{key}": value for key, value in final.items()})
        first = result.attempts[0]
        if result.chosen != 0 and first.policy is not None:
            row.update({f"first_{key}": value for key, value in _evaluate(first.policy, first.model, task,
                                                                          config).items()})
        elif result.chosen == 0:
            row.update({f"first_{key}": value for key, value in final.items()})
        return row

    settings = {"recipe": dataclasses.asdict(config.recipe_config(seed)), "goals": config.goals,
                "eval_seed": config.eval_seed}
    return cached(config.out_dir, STAGE, seed, compute, settings)


def _evaluate(policy: Any, model: Any, task: Any, config: EverySeedConfig) -> dict[str, float]:
    row = evaluate_on_true_sim({"policy": policy}, model, task, n_goals=config.goals, seed=config.eval_seed,
                               progress=False, in_surrogate=True, cloth=config.recipe_config(0).cloth or None)[0]
    return {"success": row["success"], "distance_m": row["final_distance_m"], "speed_mps": row["final_speed_mps"],
            "in_model_success": row["surrogate_success"], "filter_error_m": row["filter_recon_error_m"]}


def run_every_seed(config: EverySeedConfig) -> EverySeedResult:
    """Every seed's row (cached under ``config.out_dir``; ``config.workers`` processes)."""
    config.out_dir.mkdir(parents=True, exist_ok=True)
    return EverySeedResult(config, map_seeds(seed_row, config.seeds, config, config.workers))


def summary(result: EverySeedResult) -> dict[str, Any]:
    """The figures of the report: mean ± CI, worst seed, flagged / repaired / failed counts, real steps,
    and whether every final policy below :data:`UNTRUSTED` was flagged."""
    rows = result.rows
    success = np.array([row["final_success"] for row in rows])
    steps = np.array([row["real_steps"] for row in rows])
    ci = mean_ci(success)
    untrusted = [row["seed"] for row in rows if row["final_success"] < UNTRUSTED]
    return {"seeds": len(rows), "mean": ci.mean, "ci95": ci.half_width, "worst": float(success.min()),
            "worst_seed": int(rows[int(success.argmin())]["seed"]),
            "below_target": [row["seed"] for row in rows if row["final_success"] < WORST_TARGET],
            "flagged": sum(row["flagged"] for row in rows),
            "repaired": sum(row["status"] == "repaired" for row in rows),
            "failed": sum(row["status"] == "failed" for row in rows),
            "untrusted": untrusted, "untrusted_unflagged": [s for s in untrusted if not _row(rows, s)["flagged"]],
            "mean_real_steps": float(steps.mean()), "max_real_steps": int(steps.max()),
            "first_mean": float(np.mean([row.get("first_success", np.nan) for row in rows]))}


def _row(rows: list[dict[str, Any]], seed: int) -> dict[str, Any]:
    return next(row for row in rows if row["seed"] == seed)


def report_every_seed(result: EverySeedResult) -> str:
    """The Markdown report: caption, one row per seed, the summary in words."""
    config, rows, s = result.config, result.rows, summary(result)
    recipe = config.recipe_config(0)
    lines = headline(result) + ["## Every seed", "", f"Checked recipe (`agents.run_recipe`) on `ClothDeadlineTransport-v1`, training seeds "
             f"{_seed_list(config.seeds)}: {recipe.episodes} oscillation + {recipe.episodes} noisy min-jerk true "
             f"episodes, candidate latent dimensions {', '.join(map(str, recipe.latent_dims))} (the first is the "
             f"recipe, the others its repairs after a failed free check), {recipe.check_episodes} true check "
             f"episodes to fresh goals per candidate that reaches them{_margin_words(recipe.thresholds)}"
             f"{_confirm_words(recipe.confirm_episodes)}, and after a failed check on the cloth up to "
             f"{recipe.refits} refits on the check episodes so far. Success on {config.goals} seeded goals never used in training or checking (evaluation "
             f"seed {config.eval_seed}), true sim; \"first candidate\": the policy the recipe would have shipped "
             "without its checks (– where its model failed the free fit check and no policy was trained). Real "
             "steps: every true step the seed used (fitting, checking, repairs).", "",
             "| seed | self-check verdict | d | real steps | true-sim success | in the model | final distance (m) "
             "| final speed (m/s) | first candidate: true-sim success |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        success = f"{row['final_success']:.2f}"
        success = f"**{success}**" if row["final_success"] < WORST_TARGET else success
        first = row.get("first_success")
        lines.append(f"| {row['seed']} | {_short_verdict(row)} | {row['latent_dim']} | {row['real_steps']} | {success} | "
                     f"{row['final_in_model_success']:.2f} | {row['final_distance_m']:.3f} | "
                     f"{row['final_speed_mps']:.3f} | {'–' if first is None else f'{first:.2f}'} |")
    flagged_words = ("every one of them was flagged by a self-check before the final evaluation"
                     if not s["untrusted_unflagged"] else
                     f"NOT flagged: seeds {_seed_list(s['untrusted_unflagged'])}")
    lines += ["", f"**Mean {s['mean']:.2f} ± {s['ci95']:.2f}** (95 % CI over {s['seeds']} seeds), **worst seed "
              f"{s['worst']:.2f}** (seed {s['worst_seed']}); seeds below {WORST_TARGET}: "
              f"{_seed_list(s['below_target']) or 'none'}. Self-checks flagged {s['flagged']} of {s['seeds']} seeds' "
              f"first candidates: {s['repaired']} repaired, {s['failed']} failed (kept the best candidate, reported "
              f"as failed). Final policies below {UNTRUSTED}: {_seed_list(s['untrusted']) or 'none'}"
              + (f" — {flagged_words}" if s["untrusted"] else "") + f". Real steps per seed: mean "
              f"{s['mean_real_steps']:.0f}, most {s['max_real_steps']}.", ""]
    return "\n".join(lines + candidate_table(rows))


def _confirm_words(confirm_episodes: int) -> str:
    if not confirm_episodes:
        return ""
    return (f", {confirm_episodes} more where they all pass but one lacks the margin (a thin margin: the checks "
            "then judge all of them)")


def _margin_words(thresholds: Any) -> str:
    return (f" (all must succeed, and {thresholds.min_margin_success:g} of them with final distance and speed below "
            f"{thresholds.true_margin:g} × the task's thresholds: the margin check)")


def headline(result: EverySeedResult) -> list[str]:
    """The one-row summary table (mean, worst seed, verdict counts, real steps) under ``## Headline``."""
    config, s = result.config, summary(result)
    return ["## Headline", "",
            f"| training seeds | true-sim success on {config.goals} unseen goals: mean ± 95 % CI | worst seed | seeds below "
            f"{WORST_TARGET} | self-check: flagged / repaired / failed | real steps per seed: mean / most |",
            "|---|---|---|---|---|---|",
            f"| {s['seeds']} ({_seed_list(config.seeds)}) | **{s['mean']:.2f}** ± {s['ci95']:.2f} | "
            f"**{s['worst']:.2f}** (seed {s['worst_seed']}) | {len(s['below_target'])} | {s['flagged']} / "
            f"{s['repaired']} / {s['failed']} | {s['mean_real_steps']:.0f} / {s['max_real_steps']} |", ""]




def candidate_table(rows: list[dict[str, Any]]) -> list[str]:
    """The diagnosis: every candidate of every seed with the L-BFGS iterations of its fit and each check's
    value (failed ones in bold; – where the recipe stopped before that check)."""
    lines = ["## Every candidate's checks", "",
             "Each candidate model the recipe fitted, in order, with the L-BFGS iterations its fit ran before "
             "stopping and the value of each self-check (bold: failed; –: not reached, the recipe moved on at the "
             "first failed check). Thresholds: " + "; ".join(_thresholds(rows)) + ".", "",
             "| seed | candidate | fitted on (episodes) | fit iterations | check episodes | " + " | ".join(CHECK_NAMES)
             + " | verdict |",
             "|---|---|---|---|---|" + "---|" * len(CHECK_NAMES) + "---|"]
    for row in rows:
        for i, attempt in enumerate(row["attempts"]):
            values = {c["name"]: c for c in attempt["checks"]}
            cells = [_cell(values.get(name)) for name in CHECK_NAMES]
            lines.append(f"| {row['seed']} | {_candidate(row['attempts'], i)} | {attempt.get('fit_episodes', '–')} | "
                         f"{attempt['fit_iterations']} | {_check_episodes(attempt)} | " + " | ".join(cells)
                         + f" | {'passed' if attempt['passed'] else 'failed'} |")
    return lines + [""]


def _check_episodes(attempt: dict[str, Any]) -> str:
    """How many true check episodes the candidate ran (``"20 (confirmed)"`` after a thin margin; – before any)."""
    n = attempt.get("check_episodes")
    if not n:
        return "–"
    return f"{n} (confirmed)" if attempt.get("confirmed") else str(n)


def _cell(check: dict[str, Any] | None) -> str:
    if check is None:
        return "–"
    text = f"{check['value']:.3f}" if check["unit"] else f"{check['value']:.2f}"
    return text if check["passed"] else f"**{text}**"


def _thresholds(rows: list[dict[str, Any]]) -> list[str]:
    seen: dict[str, str] = {}
    for attempt in (a for row in rows for a in row["attempts"]):
        for c in attempt["checks"]:
            side = ">=" if c["higher_is_better"] else "<="
            seen[c["name"]] = f"{c['name']} {side} {c['threshold']:g}{' ' + c['unit'] if c['unit'] else ''}"
    return [seen[name] for name in CHECK_NAMES if name in seen]


def _candidate(attempts: list[dict[str, Any]], i: int) -> str:
    """``"d = 6"`` for a candidate of a new latent dimension, ``"refit 2, d = 6"`` for an on-policy refit."""
    refit, d = attempts[i].get("refit", 0), attempts[i]["latent_dim"]
    return f"refit {refit}, d = {d}" if refit else f"d = {d}"


def _short_verdict(row: dict[str, Any]) -> str:
    """``"passed"``, or the chain of candidates with each failed one's failed checks."""
    attempts = row["attempts"]
    if row["status"] == "passed":
        return "passed"
    chain = [f"{_candidate(attempts, i)} failed ({'; '.join(c['name'] for c in a['checks'] if not c['passed'])})"
             for i, a in enumerate(attempts) if not a["passed"]]
    if row["status"] == "repaired":
        chosen = row["chosen"]
        return "repaired: " + " → ".join(chain[:chosen] + [f"{_candidate(attempts, chosen)} passed"])
    return f"**FAILED**: {' → '.join(chain)}; kept {_candidate(attempts, row['chosen'])}"


def _seed_list(seeds: Any) -> str:
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}–{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def write_every_seed(result: EverySeedResult, stem: str | Path) -> list[Path]:
    """``stem``.md (the report), ``stem``.csv (one row per seed) and ``stem``.png (success per seed), atomically."""
    stem = Path(stem)
    md, csv_path, png = stem.with_suffix(".md"), stem.with_suffix(".csv"), stem.with_suffix(".png")
    with atomic_open(md, "w") as handle:
        handle.write(report_every_seed(result))
    columns = ["seed", "status", "flagged", "latent_dim", "real_steps", "final_success", "final_in_model_success",
               "final_distance_m", "final_speed_mps", "final_filter_error_m", "first_success", "verdict"]
    with atomic_open(csv_path, "w") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(result.rows)
    plot_every_seed(result, png)
    return [md, csv_path, png]


def plot_every_seed(result: EverySeedResult, path: Path) -> Path:
    """A bar per seed (true-sim success, coloured by verdict) with the first candidate's success as a marker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    rows = result.rows
    colours = {"passed": "tab:green", "repaired": "tab:orange", "failed": "tab:red"}
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(rows) + 2), 4.0))
    ax.bar(x, [row["final_success"] for row in rows], color=[colours[row["status"]] for row in rows])
    first = [row.get("first_success", np.nan) for row in rows]
    ax.plot(x, first, "kx", label="first candidate (no checks)")
    ax.axhline(WORST_TARGET, color="grey", lw=0.8, ls="--", label=f"{WORST_TARGET} (worst-seed target)")
    handles = ax.get_legend_handles_labels()[0] + [Patch(color=colour, label=f"self-check {status}")
                                                   for status, colour in colours.items()]
    ax.set_xticks(x, [str(row["seed"]) for row in rows])
    ax.set_xlabel("training seed")
    ax.set_ylabel(f"true-sim success ({result.config.goals} goals)")
    ax.set_ylim(-0.03, 1.05)  # a first candidate at 0 stays visible
    ax.set_title("Checked recipe: every seed's policy on the true cloth (bar colour: self-check verdict)")
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=8, ncol=5, frameon=False)
    fig.tight_layout()
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=120)
    plt.close(fig)
    return path

