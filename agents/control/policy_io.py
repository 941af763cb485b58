"""Save and reload a trained Stable-Baselines3 policy without pickle.

SB3's own ``model.save``/``load`` zip holds pickled objects, and loading it runs whatever code the
pickle names: a crafted ``.zip`` in an output folder executes on ``load``. The project therefore
reloads agents only from a file written by :func:`save_policy`:

- one ``torch.save`` file of a plain dict — the policy network's ``state_dict`` (tensors) and a
  JSON string of the settings needed to rebuild it (algorithm, observation and action spaces as
  Box bounds, ``net_arch``, ``use_sde``) — written atomically (:func:`cloth_gym.utils.atomic_open`);
- read back with ``torch.load(weights_only=True)`` and the settings with :func:`json.loads`, so
  nothing in the file can execute code. Every setting and tensor is checked before the policy is
  rebuilt; a file that does not match is a ValueError naming the file.

The reloaded object is the SB3 *policy* (``stable_baselines3.sac.policies.SACPolicy`` or the
PPO ``ActorCriticPolicy``), whose ``predict(obs, deterministic=True)`` is what
:class:`agents.control.sb3.SB3Policy` calls; it predicts exactly what the saved agent's policy predicted.
Training state (replay buffer, optimiser) is not stored: the file is for evaluation.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cloth_gym.utils import atomic_open, check_path

__all__ = ["POLICY_FORMAT", "load_agent", "load_policy", "save_policy"]

POLICY_FORMAT = "agents.policy"
_POLICY_VERSION = 1
_ALGOS = ("sac", "ppo")


def save_policy(agent: Any, path: str | os.PathLike) -> Path:
    """Write ``agent``'s (an SB3 SAC or PPO model) policy weights and settings to ``path``, atomically.

    Only a Box observation and action space and a ``policy_kwargs`` of at most ``net_arch`` and ``use_sde`` are
    supported (what :mod:`agents.control.sb3` trains); anything else is a ValueError before any write.
    Returns the path.
    """
    target = check_path(path, "path")
    settings = _settings_of(agent)
    state = {k: v.detach().cpu().clone() for k, v in agent.policy.state_dict().items()}
    buffer = io.BytesIO()
    torch.save({"format": POLICY_FORMAT, "version": _POLICY_VERSION, "settings": json.dumps(settings),
                "state_dict": state}, buffer)
    with atomic_open(target, "wb") as fh:
        fh.write(buffer.getvalue())
    return target


def load_policy(path: str | os.PathLike) -> Any:
    """The SB3 policy saved by :func:`save_policy` at ``path`` (CPU, eval mode); never unpickles code.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a policy file of this format, or its settings or tensors are
            inconsistent (each message names the file).
    """
    source = check_path(path, "path")
    if not source.is_file():
        raise FileNotFoundError(f"no policy file at {str(source)!r}")
    where = repr(str(source))
    try:
        body = torch.load(source, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt zip/pickle data or a foreign pickle
        raise ValueError(f"{where} is not a readable policy file (corrupt, truncated or not written by "
                         f"save_policy): {type(exc).__name__}: {exc}") from exc
    if not isinstance(body, dict) or body.get("format") != POLICY_FORMAT or body.get("version") != _POLICY_VERSION:
        raise ValueError(f"{where} is not a policy file of format {POLICY_FORMAT!r} version {_POLICY_VERSION}")
    try:
        settings = _check_settings(json.loads(body["settings"]))
        policy = _build_policy(settings)
        _load_weights(policy, body["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{where} is an inconsistent policy file: {type(exc).__name__}: {exc}") from exc
    policy.set_training_mode(False)
    return policy


def _settings_of(agent: Any) -> dict[str, Any]:
    """The JSON settings that rebuild ``agent.policy``; ValueError for what this format cannot store."""
    from stable_baselines3 import PPO, SAC

    if not isinstance(agent, (SAC, PPO)):
        raise ValueError(f"agent must be a stable_baselines3 SAC or PPO model, got {type(agent).__name__}")
    kwargs = dict(agent.policy_kwargs or {})
    extra = sorted(set(kwargs) - {"net_arch", "use_sde"})
    if extra:
        raise ValueError(f"agent's policy_kwargs {extra} cannot be stored (only net_arch and use_sde)")
    return {"algo": "sac" if isinstance(agent, SAC) else "ppo", "net_arch": kwargs.get("net_arch"),
            "use_sde": bool(kwargs.get("use_sde", False)),
            "observation_space": _box_json(agent.observation_space, "observation_space"),
            "action_space": _box_json(agent.action_space, "action_space")}


def _box_json(space: Any, name: str) -> dict[str, Any]:
    from gymnasium import spaces

    if not isinstance(space, spaces.Box):
        raise ValueError(f"agent's {name} must be a gymnasium Box, got {type(space).__name__}")
    return {"shape": list(space.shape), "dtype": str(space.dtype),
            "low": space.low.astype(np.float64).ravel().tolist(), "high": space.high.astype(np.float64).ravel().tolist()}


def _check_settings(settings: Any) -> dict[str, Any]:
    """The stored settings, each field checked (ValueError naming the field)."""
    if not isinstance(settings, dict) or set(settings) != {"algo", "net_arch", "use_sde", "observation_space",
                                                                    "action_space"}:
        raise ValueError("settings must hold algo, net_arch, use_sde, observation_space and action_space")
    if settings["algo"] not in _ALGOS:
        raise ValueError(f"settings algo must be one of {_ALGOS}, got {settings['algo']!r}")
    net_arch = settings["net_arch"]
    if net_arch is not None and not _valid_net_arch(net_arch):
        raise ValueError(f"settings net_arch must be a list of positive ints (or a dict of them), got {net_arch!r}")
    if type(settings["use_sde"]) is not bool:
        raise ValueError(f"settings use_sde must be a bool, got {settings['use_sde']!r}")
    for name in ("observation_space", "action_space"):
        box = settings[name]
        if not isinstance(box, dict) or set(box) != {"shape", "dtype", "low", "high"}:
            raise ValueError(f"settings {name} must hold shape, dtype, low and high")
        shape = box["shape"]
        if not (isinstance(shape, list) and shape and all(type(n) is int and 0 < n <= 1_000_000 for n in shape)):
            raise ValueError(f"settings {name} shape must be a list of positive ints, got {shape!r}")
        if box["dtype"] not in ("float32", "float64"):
            raise ValueError(f"settings {name} dtype must be float32 or float64, got {box['dtype']!r}")
        size = int(np.prod(shape))
        for bound in ("low", "high"):
            values = box[bound]
            if not (isinstance(values, list) and len(values) == size
                    and all(type(v) in (int, float) for v in values)):
                raise ValueError(f"settings {name} {bound} must be {size} numbers")
        _check_bounds(np.array(box["low"], dtype=np.float64), np.array(box["high"], dtype=np.float64), name)
    return settings


def _check_bounds(low: np.ndarray, high: np.ndarray, name: str) -> None:
    """No NaN, low <= high; the action space's bounds finite with low < high (the policy's actions are
    scaled into them: an infinite bound gives infinite actions)."""
    if np.isnan(low).any() or np.isnan(high).any() or not (low <= high).all():
        raise ValueError(f"settings {name} low and high must be numbers with low <= high")
    if name == "action_space" and not (np.isfinite(low).all() and np.isfinite(high).all() and (low < high).all()):
        raise ValueError("settings action_space low and high must be finite with low < high, got "
                         f"low {low.tolist()[:4]}, high {high.tolist()[:4]}")


def _valid_net_arch(net_arch: Any) -> bool:
    def layers(value: Any) -> bool:
        return isinstance(value, list) and all(type(n) is int and 0 < n <= 100_000 for n in value)

    if isinstance(net_arch, dict):
        return set(net_arch) <= {"pi", "vf", "qf"} and all(layers(v) for v in net_arch.values())
    return layers(net_arch)


def _build_policy(settings: dict[str, Any]) -> Any:
    """A fresh SB3 policy with the stored spaces and architecture (weights not yet loaded)."""
    from gymnasium import spaces

    boxes = {}
    for name in ("observation_space", "action_space"):
        box = settings[name]
        dtype = np.dtype(box["dtype"])
        boxes[name] = spaces.Box(low=np.array(box["low"], dtype=dtype).reshape(box["shape"]),
                                 high=np.array(box["high"], dtype=dtype).reshape(box["shape"]), dtype=dtype)
    kwargs: dict[str, Any] = {"use_sde": settings["use_sde"]}
    if settings["net_arch"] is not None:
        kwargs["net_arch"] = settings["net_arch"]
    policy_class: type[Any]  # SACPolicy or ActorCriticPolicy: both take (spaces, lr schedule, **kwargs)
    if settings["algo"] == "sac":
        from stable_baselines3.sac.policies import SACPolicy

        policy_class = SACPolicy
    else:
        from stable_baselines3.common.policies import ActorCriticPolicy

        policy_class = ActorCriticPolicy
    return policy_class(boxes["observation_space"], boxes["action_space"], lambda _: 0.0, **kwargs)


def _load_weights(policy: Any, state: Any) -> None:
    """Copy ``state`` into ``policy``: the same keys, shapes and dtypes as its own, all finite."""
    own = policy.state_dict()
    if not isinstance(state, dict) or set(state) != set(own):
        missing = sorted(set(own) - set(state)) if isinstance(state, dict) else sorted(own)
        raise ValueError(f"state_dict keys do not match the policy (missing {missing[:5]})")
    for key, tensor in state.items():
        if not isinstance(tensor, torch.Tensor) or tensor.shape != own[key].shape or tensor.dtype != own[key].dtype:
            raise ValueError(f"state_dict[{key!r}] must be a {own[key].dtype} tensor of shape {tuple(own[key].shape)}")
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise ValueError(f"state_dict[{key!r}] is not finite")
    policy.load_state_dict(state, strict=True)


def load_agent(path: str | os.PathLike) -> Any:
    """A runnable policy ``obs -> action (m)`` from either file the project writes for agents: a
    :class:`agents.control.latent_policy.LatentPolicy` file or an SB3 policy file of :func:`save_policy`
    (wrapped in :class:`agents.control.sb3.SB3Policy`). Neither unpickles code; ValueError names the file."""
    from agents.control.latent_policy import LatentPolicy
    from agents.control.sb3 import SB3Policy

    try:
        return LatentPolicy.load(path)
    except ValueError as latent_error:
        try:
            return SB3Policy(load_policy(path))
        except ValueError as sb3_error:
            raise ValueError(f"{str(path)!r} is neither a LatentPolicy file ({latent_error}) nor an SB3 policy "
                             f"file ({sb3_error})") from None
