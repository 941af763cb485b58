"""Export cloth datasets to Minari (Farama's offline-RL dataset standard), optional extra ``minari``.

``pip install "cloth-cgpdm[minari]"`` (minari with its HDF5 storage, h5py). Minari is imported
lazily, so ``cloth_gym.data`` works without it. Nothing is downloaded: datasets are written
to ``root`` (or Minari's own folder, ``MINARI_DATASETS_PATH`` / ``~/.minari/datasets``) and
loaded back from there with ``minari.load_dataset(dataset_id)``.

Episode layout (one per trajectory): ``observations`` [N, D] float32 meshes (m; the
``ClothDynamics-v0`` observation), ``actions`` [N − 1, 2] float32 (ΔY, ΔZ) m — the applied
controls u_0 … u_{N−2} (the unused last row of the authors' layout is dropped), ``rewards``
zeros (the dynamics env has no task), ``terminations`` False, ``truncations`` True on the
last step (the episode is a fixed-length rollout). The env spec is
``cloth_gym/ClothDynamics-v0`` with ``episode_steps = N − 1``.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from cloth_gym.data.dataset import ClothDataset, select_yz

__all__ = ["minari_dataset_id", "to_minari"]

ENV_ID = "cloth_gym/ClothDynamics-v0"


def minari_dataset_id(range_deg: float, version: int = 0) -> str:
    """``"cloth_gym/swing-r30-v0"``: the Minari id of range R."""
    return f"cloth_gym/swing-r{float(range_deg):g}-v{int(version)}"


@contextmanager
def _datasets_path(root: str | os.PathLike | None) -> Iterator[None]:
    if root is None:
        yield
        return
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def _import_minari() -> tuple[Any, Any]:
    """(the minari module, minari.data_collector.EpisodeBuffer); both untyped (optional extra)."""
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError as error:
        raise ImportError('Minari export needs the optional extra: pip install "cloth-cgpdm[minari]"') from error
    return minari, EpisodeBuffer


def _episodes(dataset: ClothDataset, EpisodeBuffer: Any) -> list[Any]:
    U = select_yz(dataset.U, dataset.source_files())
    buffers = []
    for i in range(dataset.n_trajectories):
        steps = dataset.n_states - 1
        truncations = np.zeros(steps, dtype=bool)
        truncations[-1] = True
        buffers.append(EpisodeBuffer(
            id=i, observations=dataset.Y[i].astype(np.float32), actions=U[i, :steps].astype(np.float32),
            rewards=np.zeros(steps), terminations=np.zeros(steps, dtype=bool), truncations=truncations,
        ))
    return buffers


def to_minari(dataset: ClothDataset, dataset_id: str | None = None, root: str | os.PathLike | None = None,
              author: str = "cloth-cgpdm", description: str | None = None) -> Any:
    """Write ``dataset`` as a Minari dataset; returns the ``minari.MinariDataset``.

    Args:
        dataset: trajectories with (ΔY, ΔZ) controls (or ΔX ≡ 0), e.g. from ``collect_dataset``.
        dataset_id: default :func:`minari_dataset_id` of its range. An existing dataset of
            that id under ``root`` is replaced.
        root: folder of Minari datasets (default Minari's); ``minari.load_dataset`` needs
            ``MINARI_DATASETS_PATH`` set to it.
    """
    import gymnasium as gym

    import cloth_gym  # noqa: F401  (registers the environments)

    minari, EpisodeBuffer = _import_minari()
    if not isinstance(dataset, ClothDataset):
        raise TypeError(f"dataset must be a ClothDataset, got {type(dataset).__name__}")
    dataset_id = dataset_id or minari_dataset_id(dataset.range_deg)
    env = gym.make(ENV_ID, episode_steps=dataset.n_states - 1, max_episode_steps=dataset.n_states - 1)
    text = description or (f"{dataset.n_trajectories} cloth trajectories of the paper's oscillation law, "
                           f"R = {dataset.range_deg:g} deg, {dataset.n_states - 1} steps at 20 Hz; observations: "
                           "8x8 mesh node coordinates (m), actions: held-edge (dY, dZ) per step (m)")
    with _datasets_path(root):
        if dataset_id in minari.list_local_datasets():
            minari.delete_dataset(dataset_id)
        try:
            with warnings.catch_warnings():  # Minari nags about unset optional metadata (permalink, email)
                warnings.filterwarnings("ignore", category=UserWarning, module="minari")
                return minari.create_dataset_from_buffers(
                    dataset_id, _episodes(dataset, EpisodeBuffer), env=env, author=author, description=text,
                    algorithm_name="oscillation law (cloth_gym.controls)",
                )
        finally:
            env.close()
