"""Judge a saved agent on the true cloth: a table (true sim and inside the model) and a GIF.

    python scripts/evaluate_agent.py --model outputs/train_agent/model_cgpdm.pt --agent outputs/train_agent/agent.pt

``--agent`` is a file the project writes for agents (a ``LatentPolicy`` file, or an SB3 policy file
of :func:`agents.control.policy_io.save_policy`; neither unpickles code: SB3 ``.zip`` files are refused),
``--model`` the ``ClothModel`` it acts on (its latent observations come from
:class:`agents.LatentObservationWrapper`). The agent runs on ``--goals`` seeded goals beside the
scripted min-jerk move and a random policy, on the true sim and inside the model on the same goals;
the table goes to ``--out-dir`` (.md/.csv) with a GIF of the first goal's episode.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import torch

from agents import ClothModel, evaluate_on_true_sim
from agents.control.latent_policy import LatentPolicy
from agents.control.policy_io import load_agent
from agents.control.surrogate import LatentLayout
from agents.loop.evaluation import HELD_OUT_SEED_OFFSET, SCRIPTED, save_policy_gif, write_tables
from cloth_gym import DeadlineTransportTask, cli

REPO_ROOT = Path(__file__).resolve().parent.parent
MAX_GOALS = 100_000


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=cli.input_file(), required=True, help="the ClothModel file the agent acts on")
    parser.add_argument("--agent", type=cli.input_file(), required=True, help="a LatentPolicy or agents.control.policy_io file")
    parser.add_argument("--goals", type=cli.integer(1, MAX_GOALS), default=50, help="seeded true-sim goals")
    parser.add_argument("--seed", type=cli.seed(), default=HELD_OUT_SEED_OFFSET,
                        help="evaluation-goal seed (agents.loop.evaluation.eval_goals; default: held out from seed-0 training)")
    parser.add_argument("--name", default=None, help="the agent's row name (default: the file name)")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "evaluate_agent")
    args = parser.parse_args(argv)
    with cli.checking(parser):
        args.loaded_model, args.policy = _load(args.model, args.agent)
    return args


def _load(model_path: Path, agent_path: Path) -> tuple[ClothModel, Any]:
    """Read the model and the agent and check that the agent acts on the model's latent observations,
    before any episode runs."""
    with cli.about("--model"):
        model = ClothModel.load(model_path)
    with cli.about("--agent"):
        policy = load_agent(agent_path)
        needed = LatentLayout.of(model.latent_dim, DeadlineTransportTask()).size
        shape = _observation_shape(policy)
        if shape is not None and shape != (needed,):
            raise ValueError(f"{str(agent_path)!r} acts on observations of shape {list(shape)}, but --model "
                             f"{str(model_path)!r} gives latent observations of size {needed}")
    return model, policy


def _observation_shape(policy: Any) -> tuple[int, ...] | None:
    if isinstance(policy, LatentPolicy):
        return (policy.obs_dim,)
    space = getattr(getattr(policy, "agent", None), "observation_space", None)
    return None if space is None else tuple(space.shape)


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    torch.set_num_threads(1)
    task = DeadlineTransportTask()
    model, policy = args.loaded_model, args.policy
    name = args.name or args.agent.stem
    rows = evaluate_on_true_sim({name: policy, "scripted min-jerk": SCRIPTED, "random": "random"}, model, task,
                                n_goals=args.goals, seed=args.seed, in_surrogate=True)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    md, csv_path = write_tables(rows, task, args.out_dir / f"evaluate_{args.agent.stem}")
    gif = save_policy_gif(policy, model, task, name, args.out_dir / f"{args.agent.stem}_true_cloth.gif", args.seed)
    print(md.read_text())
    print(f"Wrote:\n  {md}\n  {csv_path}\n  {gif}")
    return rows


if __name__ == "__main__":
    main()
