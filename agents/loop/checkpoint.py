"""The checkpoint of the model-based loop (:func:`agents.loop.mbrl.run_mbrl`): one file, ``checkpoint.npz``.

After every iteration the config, the log, the episodes, the deployed model (and the policy of
``agent="policy"``) are written as ONE file (:func:`save_state`: one atomic write, an interrupted run
leaves the previous iteration's checkpoint whole), read back without pickle (``allow_pickle=False``;
the model through :meth:`agents.ClothModel.load`, ``weights_only``) and checked part against part
(:func:`load_checkpoint`: episode count, real-step count, the model's mesh and control sizes); a
missing, corrupt or inconsistent checkpoint is a ValueError naming it. ``log.json``, ``episodes.npz``,
``model.pt`` (and ``policy.pt``) are written next to it as readable exports of the same state; nothing
reads them back.

Parts of the ``.npz``: ``state`` (UTF-8 JSON ``{"config", "log"}``), ``n`` and the episodes ``Y{i}``,
``U{i}``, ``goals`` [n, 2], ``model`` (a :class:`~agents.model.cloth_model.ClothModel` file's bytes),
``policy`` (a :class:`~agents.control.latent_policy.LatentPolicy` file's bytes, empty when none).
"""

from __future__ import annotations

import dataclasses
import io
import json
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agents.common.contracts import ClothModelLike
from agents.control.latent_policy import LatentPolicy
from agents.loop.rollouts import EpisodeBatch
from agents.model.cloth_model import ClothModel
from cloth_gym.utils import as_real_array, atomic_open

if TYPE_CHECKING:
    from agents.loop.mbrl import MBRLConfig

__all__ = ["CHECKPOINT", "checkpoint_policy", "load_checkpoint", "load_state", "save_state", "stored_config"]

CHECKPOINT = "checkpoint.npz"
_LOG_KEYS = ("iteration", "real_steps", "n_fit_episodes")


def stored_config(path: Path) -> dict[str, Any]:
    """The config dict of the checkpoint at ``path`` (its state part only); ValueError naming it."""
    try:
        with np.load(path, allow_pickle=False) as raw:
            state = json.loads(_bytes_part({"state": raw["state"]}, "state").decode("utf-8"))
        config = state["config"]
        if not isinstance(config, dict):
            raise TypeError("the config is not a dict")
    except Exception as exc:  # zipfile, zlib, numpy and json raise several types for damaged files
        raise ValueError(f"MBRL checkpoint {str(path)!r} is unreadable: {type(exc).__name__}: {exc}") from None
    return config


def save_state(out: Path, config: MBRLConfig, log: list[dict[str, Any]], data: EpisodeBatch, model: ClothModelLike,
               policy: LatentPolicy | None = None) -> None:
    """Write the checkpoint (config, log, episodes, model, policy) as one atomic file, then the readable exports."""
    state = json.dumps({"config": dataclasses.asdict(config), "log": log}, indent=1)
    with tempfile.TemporaryDirectory() as tmp:
        model_bytes = model.save(Path(tmp) / "model.pt").read_bytes()
        policy_bytes = b"" if policy is None else policy.save(Path(tmp) / "policy.pt").read_bytes()
    goals = np.stack(data.goals) if len(data.goals) == len(data.Us) > 0 else np.zeros((0, 2))
    # The arrays by name (typed Any: numpy's stubs match a ** of ndarray values against allow_pickle: bool).
    episodes: dict[str, Any] = {**{f"Y{i}": Y for i, Y in enumerate(data.Ys)}, **{f"U{i}": U for i, U in enumerate(data.Us)},
                                "n": np.array(len(data.Us)), "goals": goals}
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **episodes, state=np.frombuffer(state.encode("utf-8"), dtype=np.uint8),
                        model=np.frombuffer(model_bytes, dtype=np.uint8),
                        policy=np.frombuffer(policy_bytes, dtype=np.uint8))
    with atomic_open(out / CHECKPOINT, "wb") as fh:  # the commit point: everything below is an export
        fh.write(buffer.getvalue())
    with atomic_open(out / "log.json", "w") as fh:
        fh.write(state)
    exported = io.BytesIO()
    np.savez_compressed(exported, **episodes)
    with atomic_open(out / "episodes.npz", "wb") as fh:
        fh.write(exported.getvalue())
    with atomic_open(out / "model.pt", "wb") as fh:
        fh.write(model_bytes)
    if policy_bytes:
        with atomic_open(out / "policy.pt", "wb") as fh:
            fh.write(policy_bytes)


def load_state(out: Path, config: MBRLConfig) -> tuple[list[dict[str, Any]], EpisodeBatch | None, ClothModel | None]:
    """``(log, data, model)`` of the checkpoint in ``out`` written with ``config`` (``iterations`` may
    differ); ``([], None, None)`` when ``out`` holds no run yet. ValueError for anything else."""
    path = out / CHECKPOINT
    if not path.exists():
        leftovers = [name for name in ("log.json", "episodes.npz", "model.pt") if (out / name).exists()]
        if leftovers:
            raise ValueError(f"resume: {out} holds {leftovers} but no {CHECKPOINT} (written by an older "
                             "version, or edited): they cannot be verified as one state; use a new out_dir")
        return [], None, None
    stored, log, data, model = load_checkpoint(out)
    wanted = json.loads(json.dumps(dataclasses.asdict(config)))
    if {k: v for k, v in stored.items() if k != "iterations"} != {k: v for k, v in wanted.items() if k != "iterations"}:
        raise ValueError(f"resume: {path} was written with a different config; use a new out_dir")
    return log, data, model


def load_checkpoint(out_dir: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]], EpisodeBatch, ClothModel]:
    """``(config dict, log, episodes, model)`` of the checkpoint :func:`run_mbrl` wrote in ``out_dir``.

    Nothing is unpickled. Raises ValueError naming the checkpoint when it is missing, unreadable
    (truncated, bit-flipped), lacks a part, or its parts disagree (episode count, real steps, the
    model's mesh/control sizes vs the episodes').
    """
    path = Path(out_dir) / CHECKPOINT
    where = f"MBRL checkpoint {str(path)!r}"
    if not path.is_file():
        raise ValueError(f"{where} does not exist")
    try:
        with np.load(path, allow_pickle=False) as raw:
            parts = {key: raw[key] for key in raw.files}
    except Exception as exc:  # zipfile, zlib and numpy raise several types for damaged files
        raise ValueError(f"{where} is unreadable (truncated or corrupt): {type(exc).__name__}: {exc}") from None
    try:
        state = json.loads(_bytes_part(parts, "state").decode("utf-8"))
        config, log = state["config"], state["log"]
        data = _episodes_part(parts)
        model = _model_part(_bytes_part(parts, "model"))
        _check_consistent(config, log, data, model)
    except (KeyError, TypeError, ValueError, UnicodeDecodeError, OSError) as exc:
        raise ValueError(f"{where} is corrupt or inconsistent: {type(exc).__name__}: {exc}") from None
    return config, log, data, model


def checkpoint_policy(out_dir: str | Path) -> LatentPolicy | None:
    """The :class:`LatentPolicy` stored in ``out_dir``'s checkpoint (None when the run had none).

    Read like :func:`load_checkpoint` (no pickle; ValueError naming the checkpoint when damaged)."""
    path = Path(out_dir) / CHECKPOINT
    where = f"MBRL checkpoint {str(path)!r}"
    load_checkpoint(out_dir)  # the whole state verified first
    with np.load(path, allow_pickle=False) as raw:
        if "policy" not in raw.files or raw["policy"].size == 0:
            return None
        policy_bytes = _bytes_part({"policy": raw["policy"]}, "policy")
    with tempfile.TemporaryDirectory() as tmp:
        policy_path = Path(tmp) / "policy.pt"
        policy_path.write_bytes(policy_bytes)
        try:
            return LatentPolicy.load(policy_path)
        except ValueError as exc:
            raise ValueError(f"{where}: its policy part is corrupt: {exc}") from None


def _bytes_part(parts: dict[str, np.ndarray], key: str) -> bytes:
    array = parts[key]
    if array.dtype != np.uint8 or array.ndim != 1:
        raise ValueError(f"part {key!r} must be a 1-D uint8 array")
    return array.tobytes()


def _episodes_part(parts: dict[str, np.ndarray]) -> EpisodeBatch:
    """The episodes: ``n`` pairs ``Y{i}`` [T+1, D], ``U{i}`` [T, E], real and finite, and their goal
    offsets ``goals`` [n, 2] (m; absent or empty in checkpoints that predate them)."""
    n = parts["n"]
    if n.shape != () or n.dtype.kind not in "iu" or int(n) < 0:
        raise ValueError("part 'n' must be a non-negative integer")
    Ys, Us = [], []
    for i in range(int(n)):
        Y = as_real_array(parts[f"Y{i}"], f"part Y{i}", "a finite [T+1, D] mesh array")
        U = as_real_array(parts[f"U{i}"], f"part U{i}", "a finite [T, E] control array")
        if Y.ndim != 2 or U.ndim != 2 or Y.shape[0] != U.shape[0] + 1:
            raise ValueError(f"parts Y{i} {Y.shape} and U{i} {U.shape} must be [T+1, D] and [T, E]")
        Ys.append(parts[f"Y{i}"])
        Us.append(parts[f"U{i}"])
    goals = as_real_array(parts.get("goals", np.zeros((0, 2))), "part goals", "a finite [n, 2] array of goal offsets")
    if goals.size and goals.shape != (int(n), 2):
        raise ValueError(f"part goals must be [{int(n)}, 2], got {goals.shape}")
    return EpisodeBatch(Ys=Ys, Us=Us, goals=list(goals))


def _model_part(model_bytes: bytes) -> ClothModel:
    from agents.model.cloth_model import ClothModel

    with tempfile.TemporaryDirectory() as tmp:
        model_path = Path(tmp) / "model.pt"
        model_path.write_bytes(model_bytes)
        return ClothModel.load(model_path)


def _check_consistent(config: Any, log: Any, data: EpisodeBatch, model: ClothModelLike) -> None:
    """The log's last row counts exactly the stored episodes and steps; the model fits their shapes."""
    if not isinstance(config, dict) or not isinstance(log, list) or not log:
        raise ValueError("the state must hold a config dict and a non-empty log list")
    if any(not isinstance(row, dict) or any(type(row.get(k)) is not int for k in _LOG_KEYS) for row in log):
        raise ValueError(f"every log row must hold the integers {_LOG_KEYS}")
    if [row["iteration"] for row in log] != list(range(len(log))):
        raise ValueError("the log's iterations are not 0, 1, …")
    last = log[-1]
    if last["real_steps"] != data.n_steps:
        raise ValueError(f"the log counts {last['real_steps']} real steps, the episodes hold {data.n_steps}")
    if not 0 < last["n_fit_episodes"] <= len(data.Us):
        raise ValueError(f"the log's model was fitted on {last['n_fit_episodes']} episodes; {len(data.Us)} are stored")
    if any(Y.shape[1] != model.observation_dim for Y in data.Ys) or \
            any(U.shape[1] != model.control_dim for U in data.Us):
        raise ValueError(f"the model (D = {model.observation_dim}, E = {model.control_dim}) does not match "
                         "the stored episodes' mesh/control sizes")
