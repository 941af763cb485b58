"""The model-based loop on several seeds: does it ever deploy a worse policy? (keep-best, :func:`agents.run_mbrl`).

For each seed, :func:`agents.run_mbrl` (policy route, d = ``POLICY_LATENT_DIM``, keep-best on) runs
``iterations`` iterations with ``eval_goals`` evaluation goals. The report gives per seed and
iteration the deployed policy's success, the newly trained candidate's, which iteration's policy
is deployed, and the largest drop of the deployed success between consecutive iterations (the
target: none larger than :data:`MAX_DROP`). Cached per seed (:mod:`agents.studies.cache`, stage
``"loop"``); each seed's loop checkpoints under ``out_dir/loop_seed<s>`` and resumes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.loop.mbrl import CHECKPOINT, POLICY_LATENT_DIM, MBRLConfig, run_mbrl
from agents.studies.cache import cached, check_backend, distinct_seeds, map_seeds
from cloth_gym.utils import check_int

MAX_DROP = 0.1
"""The largest drop of the deployed success between consecutive iterations the loop may show."""


@dataclass(frozen=True)
class LoopStudyConfig:
    """``seeds``; ``loop``: :class:`MBRLConfig` fields (not ``seed``) over the defaults below; ``workers``
    and ``backend`` (:func:`agents.studies.cache.map_seeds`: "local" or "ray") say where the seeds run, not
    what they compute (no part of the cached settings)."""

    seeds: tuple[int, ...] = (0, 1, 2)
    loop: dict[str, Any] = field(default_factory=dict)
    workers: int = 1
    backend: str = "local"
    out_dir: Path = Path("outputs") / "loop_study"

    def __post_init__(self) -> None:
        object.__setattr__(self, "seeds", distinct_seeds(self.seeds))
        object.__setattr__(self, "workers", check_int(self.workers, "workers", minimum=1))
        object.__setattr__(self, "backend", check_backend(self.backend))
        if not isinstance(self.loop, dict) or "seed" in self.loop:
            raise ValueError(f"loop must be a dict of MBRLConfig fields without 'seed', got {self.loop!r}")
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        self.mbrl_config(0)

    def mbrl_config(self, seed: int) -> MBRLConfig:
        settings = {"iterations": 3, "eval_goals": 20, "agent": "policy", "latent_dim": POLICY_LATENT_DIM,
                    **self.loop}
        return MBRLConfig(**settings, seed=seed)


@dataclass
class LoopStudyResult:
    config: LoopStudyConfig
    logs: list[dict[str, Any]]  # per seed: {"seed", "log"}


def seed_loop(seed: int, config: LoopStudyConfig) -> dict[str, Any]:
    folder = config.out_dir / f"loop_seed{seed}"

    def compute() -> dict[str, Any]:
        log = run_mbrl(config.mbrl_config(seed), folder, resume=(folder / CHECKPOINT).exists(), progress=False)
        return {"seed": seed, "log": log}

    return cached(config.out_dir, "loop", seed, compute, dataclasses.asdict(config.mbrl_config(seed)))


def run_loop_study(config: LoopStudyConfig) -> LoopStudyResult:
    config.out_dir.mkdir(parents=True, exist_ok=True)
    return LoopStudyResult(config, map_seeds(seed_loop, config.seeds, config, config.workers,
                                                    backend=config.backend))


def largest_drop(log: list[dict[str, Any]]) -> float:
    """The largest decrease of the deployed success between consecutive iterations (0 when none)."""
    return max([0.0] + [a["success_rate"] - b["success_rate"] for a, b in zip(log, log[1:])])


def report_loop_study(result: LoopStudyResult) -> str:
    config = result.config
    mbrl = config.mbrl_config(0)
    n = mbrl.iterations
    lines = ["## The loop, every seed", "",
             f"`agents.run_mbrl`, policy route (d = {mbrl.latent_dim}, keep-best), {n} iterations, "
             f"{mbrl.initial_episodes} + {mbrl.initial_episodes} initial episodes and {mbrl.episodes_per_iter} more per "
             f"iteration, judged on the loop's own {mbrl.eval_goals} evaluation goals. Cells: the deployed policy's "
             "success (the newly trained candidate's in brackets; ← k: iteration k's policy kept). Largest drop: of "
             f"the deployed success between consecutive iterations (target ≤ {MAX_DROP}).", "",
             "| seed | " + " | ".join(f"iteration {i}" for i in range(n)) + " | largest drop | all true steps |",
             "|---|" + "---|" * (n + 2)]
    for entry in result.logs:
        log = entry["log"]
        cells = []
        for row in log:
            kept = "" if row["deployed_iteration"] == row["iteration"] else f" ← {row['deployed_iteration']}"
            cells.append(f"{row['success_rate']:.2f} ({row['candidate_success_rate']:.2f}){kept}")
        lines.append(f"| {entry['seed']} | " + " | ".join(cells) + f" | {largest_drop(log):.2f} | "
                     f"{log[-1]['all_true_steps']} |")
    return "\n".join(lines + [""])
