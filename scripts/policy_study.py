"""Policies trained inside the learned cloth model, judged on the true cloth: seeds, ablations, baselines,
a learning curve against real steps and adaptation to cloths the model was not fitted on.

The study is :mod:`agents.studies.policy_study` (its docstring lists the rows; one flag per field of
``PolicyStudyConfig``); ``--checked`` runs :mod:`agents.studies.every_seed` instead (with ``--adapt``:
:mod:`agents.studies.adaptation`). Results are cached per (stage, seed) as JSON under ``--out-dir``;
``--backend ray`` runs the seeds as Ray tasks (``RAY_ADDRESS``: an existing cluster), with the same results.

    OMP_NUM_THREADS=1 python scripts/policy_study.py --seeds 0 1 2 --goals 50 --curve --adapt --docs
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from agents.paper.executors import BACKENDS
from agents.studies import policy_study as study
from agents.studies.adaptation import AdaptationConfig, report_adaptation, run_adaptation, write_adaptation
from agents.studies.cache import seed_backend
from agents.studies.every_seed import EverySeedConfig, report_every_seed, run_every_seed, write_every_seed
from cloth_gym import cli
from cloth_gym.sim import ClothConfig
from cloth_gym.utils import cli_int, field_overrides

REPO_ROOT = Path(__file__).resolve().parent.parent


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=cli.seed(study.SEED_OFFSETS), nargs="+", default=[0, 1, 2], help="training seeds")
    parser.add_argument("--goals", type=cli_int(1), default=50, help="seeded true-sim evaluation goals")
    parser.add_argument("--episodes", type=cli_int(1), default=8, help="true episodes of each kind to fit on")
    parser.add_argument("--ppo-steps", type=cli_int(0), default=300_000, help="PPO surrogate steps (0: no PPO rows)")
    parser.add_argument("--policy-iterations", type=cli_int(1), default=None,
                        help="LatentPolicy training iterations (default: LatentPolicyConfig's)")
    parser.add_argument("--select-dims", type=cli.integer(1, 64), nargs="+", default=list(study.PolicyStudyConfig.select_dims),
                        help="latent dimensions whose policies are chosen among on true episodes")
    parser.add_argument("--select-episodes", type=cli_int(1), default=10,
                        help="true episodes per candidate of that choice (real steps, counted)")
    parser.add_argument("--ablations", action=argparse.BooleanOptionalAction, default=True,
                        help="the ablation rows and the chosen-on-true-episodes row (--no-ablations: the recipe, "
                             "d = 3, the MPC and the baselines only)")
    parser.add_argument("--balanced-sides", action="store_true",
                        help="the min-jerk training goals alternate between the two sides (initial_episodes(balanced_sides=True))")
    parser.add_argument("--branch-fraction", type=cli.fraction(), default=0.25,
                        help="the branched row: this share of every training batch starts at the real latent states "
                             "of the min-jerk training episodes (0: no such row)")
    parser.add_argument("--curve", action="store_true", help="success vs real steps (1, 2, 4 and --episodes of each kind)")
    parser.add_argument("--adapt", action="store_true", help="adaptation to the cloth variants")
    parser.add_argument("--sb3", action="store_true",
                        help="SB3 agents in the surrogates: SAC in the CGPDM, SAC and PPO in the PCALinear model")
    parser.add_argument("--sac-steps", type=cli_int(1), default=200_000, help="SAC surrogate steps (--sb3)")
    parser.add_argument("--sac-true", action="store_true",
                        help="model-free SAC on the true sim, one run per training seed, judged on the same goals")
    parser.add_argument("--sac-true-steps", type=cli_int(1), default=100_000, help="true-sim steps of --sac-true")
    parser.add_argument("--sac-true-eval-every", type=cli_int(1), default=10_000,
                        help="true-sim steps between the points of --sac-true's learning curve (10 of the goals)")
    parser.add_argument("--adapt-episodes", type=cli_int(1), default=8,
                        help="K/2: true episodes of each kind collected on the new cloth")
    parser.add_argument("--adapt-data", choices=["new", "all"], default="new",
                        help="the refit on the new cloth: its K episodes alone (default) or with the nominal episodes")
    parser.add_argument("--adapt-variants", nargs="+", choices=list(study.VARIANTS), default=list(study.VARIANTS),
                        help="the cloths of --adapt (default all)")
    parser.add_argument("--adapt-source", choices=["explore", "policy"], default="explore",
                        help="the K episodes on the new cloth: explore = the oscillation law and noisy min-jerk "
                             "moves (as the nominal data); policy = the nominal policy with exploration noise")
    parser.add_argument("--adapt-branch", type=cli.fraction(), default=0.0,
                        help="share of each training batch of the adapted policy started at the real states of the "
                             "goal-directed new episodes (0: none)")
    parser.add_argument("--adapt-loop", type=cli_int(0), default=0,
                        help="iterations of the model-based loop on the new cloth (agents.run_mbrl with the policy "
                             "route, MBRLConfig.cloth; its first collection = the K episodes): the policy after its "
                             "last iteration is judged. 0 (default): one refit on the K episodes (--adapt-data)")
    parser.add_argument("--adapt-mode", choices=["fresh", "continue"], default="fresh",
                        help="after the refit on the new cloth: a fresh recipe policy (default) or the nominal "
                             "policy trained 100 iterations further")
    parser.add_argument("--cloth", nargs="+", default=[], metavar="FIELD=VALUE",
                        help="the true cloth of the main stage and --curve (data, evaluation, MPC): ClothConfig "
                             "fields, e.g. --cloth drag_nodes=alternating damping_stiffness=0 (not with --adapt, "
                             "--sb3 or --sac-true)")
    parser.add_argument("--checked", action="store_true",
                        help="the checked recipe (agents.run_recipe: self-checks, repair) on every seed instead of the "
                             "comparison: one row per seed with its verdict and real steps (agents.studies.every_seed; "
                             "--docs: docs/<docs-name>.md/.csv/.png); only with --seeds/--goals/--episodes/"
                             "--policy-iterations/--cloth/--workers/--backend/--out-dir")
    parser.add_argument("--workers", type=cli_int(1), default=1, help="processes (one seed each)")
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="where the seeds run: local processes or Ray tasks (RAY_ADDRESS: an existing cluster); "
                             "the results are the same")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "policy_study")
    parser.add_argument("--docs", action="store_true", help="also write docs/<docs-name>.md/.csv and the curve figure")
    parser.add_argument("--docs-name", default="policy_study", help="file stem of the tables (default policy_study)")
    args = parser.parse_args(argv)
    with cli.checking(parser):  # cross-flag rules and the cloth, before any work
        if len(set(args.seeds)) != len(args.seeds):
            raise cli.FlagError("--seeds", f"each seed at most once, got {args.seeds}")
        if len(set(args.select_dims)) != len(args.select_dims):
            raise cli.FlagError("--select-dims", f"each dimension at most once, got {args.select_dims}")
        with cli.about("--cloth"):
            args.cloth = field_overrides(ClothConfig, args.cloth, "--cloth")  # the ClothConfig fields
            ClothConfig(**args.cloth)  # refuse an invalid cloth before any work
        clashing = [flag for flag, on in (("--adapt", args.adapt), ("--sb3", args.sb3), ("--sac-true", args.sac_true))
                    if on]
        if args.checked and (set(clashing) - {"--adapt"} or args.curve):
            raise cli.FlagError("--checked", "runs the checked recipe (with --adapt: on the --adapt-variants cloths "
                                "beside its from-scratch ceiling) only; drop --curve, --sb3 and --sac-true")
        if args.cloth and clashing:
            raise cli.FlagError("--cloth", f"applies to the main stage and --curve only; drop {', '.join(clashing)}")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    study.check_out_dir_cloth(args.out_dir, args.cloth)
    folders = [args.out_dir] + ([REPO_ROOT / "docs"] if args.docs else [])  # the tables go into each
    if args.checked and args.adapt:
        with seed_backend(args.backend):
            adaptation = run_adaptation(AdaptationConfig(
                seeds=tuple(args.seeds), variants=tuple(args.adapt_variants), goals=args.goals,
                eval_seed=study.EVAL_SEED, workers=args.workers, out_dir=args.out_dir))
        print(report_adaptation(adaptation))
        for folder in folders:
            write_adaptation(adaptation, folder / args.docs_name)
    elif args.checked:
        recipe: dict[str, Any] = {"episodes": args.episodes, "cloth": args.cloth}
        if args.policy_iterations is not None:
            recipe["policy"] = {"iterations": args.policy_iterations}
        with seed_backend(args.backend):
            every = run_every_seed(EverySeedConfig(seeds=tuple(args.seeds), goals=args.goals, eval_seed=study.EVAL_SEED,
                                                   recipe=recipe, workers=args.workers, out_dir=args.out_dir))
        print(report_every_seed(every))
        for folder in folders:
            write_every_seed(every, folder / args.docs_name)
    else:
        fields = {f.name for f in dataclasses.fields(study.PolicyStudyConfig)} - {"references"}  # one flag each
        result = study.run_policy_study(study.PolicyStudyConfig(**{name: getattr(args, name) for name in fields},
                                                                references=REPO_ROOT / "docs"))
        text = study.report_policy_study(result)
        print(text)
        for folder in folders:
            study.write_policy_study(result, folder / args.docs_name, text)


if __name__ == "__main__":
    main()
