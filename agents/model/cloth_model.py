"""The cloth's learned model: a latent dynamics model (CGPDM API) seen through a mesh frame.

Conventions (as :mod:`cloth_gym`): a mesh ``Y`` is ``[..., D]`` with ``D = 3·n_nodes``,
node-major ``(x, y, z)`` per node, meters, world frame. Controls ``U`` are per-step deltas of
the held edge, meters: ``E = 2`` means ``(ΔY, ΔZ)`` with ``ΔX = 0``, ``E = 3`` means
``(ΔX, ΔY, ΔZ)``; row ``t`` drives ``y_t → y_{t+1}``. The *held edge* ``ee`` [3] is the mean of
the held nodes (default the corners 56 and 63, which the robot holds); along a control
sequence it is known exactly: ``ee_t = ee_0 + Σ_{s<t} u_s`` (3-D padded).

Frames
------
``"world"``: the inner model is fit on the world-frame meshes, as in the paper.
``"held_edge"``: before fitting, every training mesh has its own held-edge position (mean of
its held nodes) subtracted from every node; the inner model learns the cloth's shape relative
to the hands, and predictions add the held edge back along its path from the controls. The
latent dimensions then describe the swing, not where the hands are.
``"held_edge_xy"``: as ``"held_edge"`` but only the held edge's horizontal position (x, y) is
subtracted; heights stay as in the world, so a surface at a fixed height (the lay-flat task's
table top) is at one height for the inner model.

In every frame the held nodes come out exactly on their known path, ``ee_t + offset_k``
(for the two corners ``ee_t ∓ (side/2, 0, 0)``, ``side`` measured on the training meshes),
with predictive variance 0.

Rooms: the frame transforms as array functions in :mod:`agents.model.frames` (``FRAMES``,
``HELD_NODES`` defined there), the file format of :meth:`ClothModel.save`/:meth:`ClothModel.load`
(digests, the inner-class registry, :func:`register_inner_model`) in :mod:`agents.model.model_file`;
this module re-exports those names.
"""

from __future__ import annotations

import copy
import math
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, NamedTuple, TypeVar, overload

import numpy as np
import torch

from agents.model.frames import (
    FRAMES,
    HELD_NODES,
    ArrayLike,
    check_held_nodes,
    check_mesh_dim,
    corner_offsets,
    finite_array,
    frame_meshes,
    frame_shift,
    held_mean,
    nodes,
    pad_deltas,
    place,
    zero_held,
)
from agents.model.model_file import REQUIRED_METHODS, read_model_file, register_inner_model, write_model_file
from cloth_gym.utils import check_int

__all__ = ["FRAMES", "HELD_NODES", "ClothModel", "ClothRollout", "check_sequences", "register_inner_model"]

EE0_TOLERANCE_M = 1e-3  # starts farther than this from their mean: calls that default ee0 to the mean warn
FRAME_TOLERANCE_M = 1e-6  # a loaded inner model's mean held edge must match the file's frame within this

_ArrayT = TypeVar("_ArrayT", np.ndarray, torch.Tensor)


class ClothRollout(NamedTuple):
    """World-frame open-loop trajectories (numpy). Without samples: ``X`` [B, T+1, d],
    ``Y`` [B, T+1, D] (meters), ``ee`` [B, T+1, 3] (held-edge path, meters); with ``n_samples = S``
    each gets an extra axis ``S`` after ``B`` (``ee`` is the same for every sample)."""

    X: np.ndarray
    Y: np.ndarray
    ee: np.ndarray


class ClothModel:
    """A latent dynamics model of the held cloth, in world-frame meshes.

    Args:
        model: the inner model, any object with the CGPDM API (``fit``, ``predict``,
            ``rollout``, ``dynamics``, ``decode``, ``encode``, ``save``/``load``, ``x0``,
            ``latent_dim``), e.g. ``cgpdm.CGPDM(3, "advanced")`` or ``cgpdm.baselines.PCALinear(10)``.
        frame: ``"held_edge"`` (the inner model sees meshes relative to the held edge),
            ``"held_edge_xy"`` (relative to its horizontal position only, heights as in the world:
            for a cloth that meets a surface at a fixed height) or ``"world"`` (the paper's
            setting). See the module docstring and :mod:`agents.model.frames`.
        held_nodes: indices of the held mesh nodes (default the corners 56 and 63).

    After :meth:`fit`: :attr:`train_starts` [P, 3] are the training sequences' own initial held-edge
    positions (each from its first mesh's held nodes: real recordings do not start at one point),
    :attr:`ee0` [3] their mean, the default start of :meth:`predict`/:meth:`rollout` when no ``ee0``
    is given (a call that relies on it while the starts differ by more than 1 mm warns: pass each
    sequence's own start, e.g. ``held_edge_of(Y[0])``), :attr:`held_offsets`
    [n_held, 3] the held nodes' positions relative to the held edge (two nodes:
    ``∓(side/2, 0, 0)``, ordered by X, with ``side`` the mean distance between them in the
    training meshes; otherwise the mean offsets), :attr:`side` that distance (m).

    Every method validates all its inputs before it changes anything: a call that raises leaves
    the model as it was (a failed :meth:`fit` keeps the previous fit, inner model included).
    Inputs are real arrays (:func:`cloth_gym.utils.as_real_array`: complex, string, boolean and
    ragged inputs are refused, naming the argument); empty batches (B = 0) give empty results.
    """

    def __init__(self, model: Any, frame: str = "held_edge", held_nodes: Sequence[int] = HELD_NODES) -> None:
        missing = [m for m in REQUIRED_METHODS if not callable(getattr(model, m, None))]
        if missing:
            raise TypeError(f"model must have the CGPDM API; {type(model).__name__} lacks {missing}")
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        self._model = model
        self._frame = frame
        self._held = check_held_nodes(held_nodes)
        self._fitted = False

    # ------------------------------------------------------------------ properties

    @property
    def model(self) -> Any:
        """The inner latent dynamics model."""
        return self._model

    @property
    def frame(self) -> str:
        """``"held_edge"`` or ``"world"``."""
        return self._frame

    @property
    def held_nodes(self) -> tuple[int, ...]:
        """Indices of the held nodes."""
        return self._held

    @property
    def latent_dim(self) -> int:
        """``d`` of the inner model."""
        return int(self._model.latent_dim)

    @property
    def control_dim(self) -> int:
        """``E`` (2: ΔY, ΔZ; 3: ΔX, ΔY, ΔZ)."""
        self._require_fitted()
        return self._E

    @property
    def observation_dim(self) -> int:
        """``D = 3·n_nodes``."""
        self._require_fitted()
        return self._D

    @property
    def n_nodes(self) -> int:
        """Number of mesh nodes, ``D / 3``."""
        return self.observation_dim // 3

    @property
    def x0(self) -> np.ndarray:
        """[d] the inner model's initial latent state (numpy)."""
        self._require_fitted()
        return np.asarray(self._model.x0, dtype=np.float64).copy()

    @property
    def ee0(self) -> np.ndarray:
        """[3] default initial held-edge position, m (see the class docstring)."""
        self._require_fitted()
        return self._ee0.copy()

    @property
    def train_starts(self) -> np.ndarray:
        """[P, 3] each training sequence's initial held-edge position (mean of its first mesh's held nodes), m."""
        self._require_fitted()
        return self._starts.copy()

    @property
    def ee0_spread(self) -> float:
        """Largest distance (m) of a training sequence's initial held edge from :attr:`ee0`."""
        self._require_fitted()
        return self._ee0_spread

    @property
    def held_offsets(self) -> np.ndarray:
        """[n_held, 3] positions of the held nodes relative to the held edge, m."""
        self._require_fitted()
        return self._offsets.copy()

    @property
    def side(self) -> float:
        """Distance between the first and last held node in the training meshes, m."""
        self._require_fitted()
        return self._side

    # ------------------------------------------------------------------ frame transforms

    def held_edge_of(self, Y: ArrayLike) -> np.ndarray:
        """Held-edge positions (mean of the held nodes) of meshes ``Y`` [..., D] -> [..., 3] (numpy)."""
        Y = finite_array(Y, "Y")
        check_mesh_dim(Y.shape[-1], self._held, "Y")
        return held_mean(Y, self._held)

    def to_frame(self, Y: ArrayLike, ee: ArrayLike | None = None) -> np.ndarray:
        """World meshes ``Y`` [..., D] -> the inner model's frame [..., D] (numpy). ``ee`` [..., 3]
        defaults to the meshes' own held edge; ignored in the world frame."""
        Y = finite_array(Y, "Y")
        check_mesh_dim(Y.shape[-1], self._held, "Y")
        if self._frame == "world":
            return Y.copy()
        ee = held_mean(Y, self._held) if ee is None else finite_array(ee, "ee")
        if ee.shape != Y.shape[:-1] + (3,):
            raise ValueError(f"ee must have shape {Y.shape[:-1] + (3,)} for Y of shape {Y.shape}, got {ee.shape}")
        return frame_meshes(Y, ee, self._frame)

    def to_world(self, Y_frame: ArrayLike, ee: ArrayLike) -> np.ndarray:
        """Inner-frame meshes [..., D] and held-edge positions ``ee`` [..., 3] -> world meshes
        [..., D] (numpy), the held nodes placed exactly at ``ee + held_offsets``."""
        self._require_fitted()
        Y_frame = finite_array(Y_frame, "Y_frame")
        ee = finite_array(ee, "ee")
        if Y_frame.shape[-1] != self._D or ee.shape != Y_frame.shape[:-1] + (3,):
            raise ValueError(f"Y_frame [..., {self._D}] and ee [..., 3] must share leading dimensions, "
                             f"got {Y_frame.shape} and {ee.shape}")
        return self._place(Y_frame, ee)

    def held_edge_path(self, U: ArrayLike, ee0: ArrayLike | None = None) -> np.ndarray:
        """Held-edge path ``ee0 + [0, u_0, u_0 + u_1, …]`` for controls ``U`` [..., T, E] -> [..., T+1, 3] (m).

        ``E = 2`` deltas are padded to ``(0, ΔY, ΔZ)``. ``ee0`` is [3] or [..., 3] (the leading
        dimensions of ``U``); default :attr:`ee0`.
        """
        U = self._check_controls(U, "U", min_ndim=2)
        ee0 = self._initial_edge(ee0, U.shape[:-2])
        deltas = pad_deltas(U)
        steps = np.concatenate([np.zeros(U.shape[:-2] + (1, 3)), np.cumsum(deltas, axis=-2)], axis=-2)
        return ee0[..., None, :] + steps

    # ------------------------------------------------------------------ fitting

    def fit(self, Ys: Sequence[ArrayLike], Us: Sequence[ArrayLike],
            validation: tuple[Sequence[ArrayLike], Sequence[ArrayLike]] | None = None,
            **fit_kwargs: Any) -> ClothModel:
        """Fit the inner model on world-frame training sequences.

        Args:
            Ys: P meshes [N_p, D] (world frame, m), D = 3·n_nodes with the held nodes in range.
            Us: P controls [N_p − 1, E] or [N_p, E] (last row unused), E = 2 or 3.
            validation: optional ``(Ys_val, Us_val)`` in the same layout, transformed to the
                frame and passed on as the inner ``fit(validation=...)`` (early stopping).
            **fit_kwargs: passed to the inner model's ``fit`` (``max_iter``, ``optimise_latents``, …).

        Returns:
            ``self``.
        """
        Y_list, U_list = check_sequences(Ys, Us, "Ys", "Us", self._held)
        ee_list = [held_mean(Y, self._held) for Y in Y_list]
        D, E = Y_list[0].shape[1], U_list[0].shape[1]
        geometry = self._geometry(Y_list, ee_list)
        inner_Ys = [self._frame_meshes(Y, ee) for Y, ee in zip(Y_list, ee_list)]
        if validation is not None:
            if not (isinstance(validation, (tuple, list)) and len(validation) == 2):
                raise ValueError("validation must be a pair (Ys_val, Us_val)")
            val_Y, val_U = check_sequences(validation[0], validation[1], "validation Ys", "validation Us",
                                           self._held, expect=(D, E))
            fit_kwargs["validation"] = ([self._frame_meshes(Y, held_mean(Y, self._held)) for Y in val_Y], val_U)
        self._fit_inner(inner_Ys, U_list, D, fit_kwargs)
        self._D, self._E = D, E
        self._ee0, self._ee0_spread, self._offsets, self._side, self._starts, self._edge_mean = geometry
        self._fitted = True
        return self

    def _fit_inner(self, inner_Ys: list[np.ndarray], U_list: list[np.ndarray], D: int,
                   fit_kwargs: dict[str, Any]) -> None:
        """The inner fit; if it raises (or reports another D), the inner model is put back as it was."""
        try:
            snapshot = copy.deepcopy(self._model)
        except Exception:  # an inner model that cannot be copied: it must itself leave its state on failure
            snapshot = None
        try:
            self._model.fit(inner_Ys, U_list, **fit_kwargs)
            inner_D = getattr(self._model, "observation_dim", D)
            if inner_D != D:
                raise ValueError(f"the inner model reports D = {inner_D} after fitting on D = {D} meshes")
        except BaseException:
            if snapshot is not None:
                self._model = snapshot
            raise

    def _geometry(self, Y_list: list[np.ndarray], ee_list: list[np.ndarray]) -> tuple:
        """``(ee0, spread, held offsets, side, starts [P, 3], mean held edge [3])`` of the training meshes."""
        starts = np.stack([ee[0] for ee in ee_list])
        ee0 = starts.mean(0)
        spread = float(np.linalg.norm(starts - ee0, axis=1).max())
        held = np.concatenate([Y.reshape(Y.shape[0], -1, 3)[:, list(self._held)] for Y in Y_list])  # [N, h, 3]
        ee = np.concatenate(ee_list)
        offsets = (held - ee[:, None]).mean(0)
        side = float(np.linalg.norm(held[:, -1] - held[:, 0], axis=1).mean()) if len(self._held) > 1 else 0.0
        if len(self._held) == 2:
            offsets = corner_offsets(offsets, side)
        return ee0, spread, offsets, side, starts, ee.mean(0)

    # ------------------------------------------------------------------ prediction

    @overload
    def predict(self, U: ArrayLike, ee0: ArrayLike | None = None, return_var: Literal[False] = False) -> np.ndarray:
        ...

    @overload
    def predict(self, U: ArrayLike, ee0: ArrayLike | None, return_var: Literal[True]) -> tuple[np.ndarray, np.ndarray]:
        ...

    @overload
    def predict(self, U: ArrayLike, ee0: ArrayLike | None = None, *,
                return_var: Literal[True]) -> tuple[np.ndarray, np.ndarray]:
        ...

    @overload
    def predict(self, U: ArrayLike, ee0: ArrayLike | None = None,
                return_var: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        ...

    def predict(self, U: ArrayLike, ee0: ArrayLike | None = None,
                return_var: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Open-loop world-frame prediction from the inner model's ``x0`` under controls ``U``.

        Args:
            U: [T, E] controls (m per step).
            ee0: [3] this sequence's initial held-edge position (m), e.g. ``held_edge_of(Y[0])`` of
                a recorded sequence; default :attr:`ee0` (the training starts' mean).
            return_var: also return the inner model's decoder variance (m²), held nodes 0.

        Returns:
            ``Y`` [T+1, D] (m, numpy), and ``var`` [T+1, D] if ``return_var``.
        """
        self._require_fitted()
        U = self._check_controls(U, "U", exact_ndim=2)
        ee = self.held_edge_path(U, self._initial_edge(ee0, ()))
        mean, var = self._model.predict(U, return_var=True)
        Y = self._place(np.asarray(mean, dtype=np.float64), ee)
        if not return_var:
            return Y
        return Y, self._zero_held(np.asarray(var, dtype=np.float64))

    def rollout(self, U: ArrayLike, x0: ArrayLike | None = None, ee0: ArrayLike | None = None,
                n_samples: int | None = None, seed: int | None = None) -> ClothRollout:
        """Batched open-loop trajectories, world frame.

        Args:
            U: [B, T, E] controls.
            x0: initial latent state [d] or [B, d]; default the inner model's ``x0``.
            ee0: initial held edge [3] (shared) or [B, 3] (each sequence's own start, e.g.
                ``held_edge_of(Y[:, 0])``), m; default :attr:`ee0`.
            n_samples: ``None`` (mean propagation) or ``S`` sampled latent trajectories per sequence.
            seed: seed of the samples (``None``: the inner model's generator).

        Returns:
            :class:`ClothRollout` ``(X, Y, ee)``; shapes there (B = 0 gives empty arrays).
        """
        self._require_fitted()
        U = self._check_controls(U, "U", exact_ndim=3)
        ee = self.held_edge_path(U, self._initial_edge(ee0, U.shape[:1]))  # [B, T+1, 3]
        if U.shape[0] == 0:
            return self._empty_rollout(U, x0, n_samples, seed)
        X, Y_inner = self._model.rollout(U, x0=x0, n_samples=n_samples, seed=seed)
        X, Y_inner = np.asarray(X, dtype=np.float64), np.asarray(Y_inner, dtype=np.float64)
        if n_samples is not None:
            ee = np.broadcast_to(ee[:, None], Y_inner.shape[:-1] + (3,))
        return ClothRollout(X=X, Y=self._place(Y_inner, ee), ee=np.array(ee))

    def _empty_rollout(self, U: np.ndarray, x0: ArrayLike | None, n_samples: int | None,
                       seed: int | None) -> ClothRollout:
        """The B = 0 rollout (empty arrays of the documented shapes), after checking the other arguments."""
        d, T = self.latent_dim, U.shape[1]
        if x0 is not None and finite_array(x0, "x0").shape not in ((d,), (0, d)):
            raise ValueError(f"x0 must have shape [{d}] or [B=0, {d}], got {np.shape(x0)}")
        lead = (0,) if n_samples is None else (0, check_int(n_samples, "n_samples", minimum=1))
        if seed is not None:
            check_int(seed, "seed", minimum=0)
        return ClothRollout(X=np.zeros(lead + (T + 1, d)), Y=np.zeros(lead + (T + 1, self._D)),
                            ee=np.zeros(lead + (T + 1, 3)))

    # ------------------------------------------------------------------ latent interface

    def encode(self, Y: ArrayLike, ee: ArrayLike | None = None, x_prior: ArrayLike | None = None,
               prior_var: float | ArrayLike | None = None, **kwargs: Any) -> torch.Tensor:
        """Latent states of world meshes ``Y`` [B, D] -> torch [B, d] (B = 0: empty; the inner ``encode`` on the
        frame's meshes). ``ee`` [B, 3]: the held edge (default the mean of the held nodes of ``Y``;
        unused in the world frame). Other arguments go to the inner ``encode``."""
        self._require_fitted()
        Y = finite_array(Y, "Y")
        if Y.ndim != 2 or Y.shape[1] != self._D:
            raise ValueError(f"Y must have shape [B, {self._D}], got {Y.shape}")
        if ee is not None:
            ee = finite_array(ee, "ee")
            if ee.shape != (Y.shape[0], 3):
                raise ValueError(f"ee must have shape [B={Y.shape[0]}, 3], got {ee.shape}")
        inner_Y = self._frame_meshes(Y, held_mean(Y, self._held) if ee is None else ee)
        if Y.shape[0] == 0:  # an empty batch: empty latents (the inner encode is not asked about B = 0)
            return torch.zeros((0, self.latent_dim), dtype=getattr(self._model, "dtype", torch.float64))
        return self._model.encode(inner_Y, x_prior=x_prior, prior_var=prior_var, **kwargs)

    def decode(self, X: ArrayLike, ee: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
        """Latent states ``X`` [B, d] and held edges ``ee`` [B, 3] (m) -> world-frame
        ``(mean [B, D], var [B, D])`` torch tensors; held nodes exactly at ``ee + held_offsets``, var 0."""
        self._require_fitted()
        mean, var = self._model.decode(X)
        ee_t = torch.as_tensor(finite_array(ee, "ee"), dtype=mean.dtype, device=mean.device)
        if ee_t.shape != (mean.shape[0], 3):
            raise ValueError(f"ee must have shape [B={mean.shape[0]}, 3], got {tuple(ee_t.shape)}")
        return self._place(mean, ee_t), self._zero_held(var)

    def dynamics(self, x: ArrayLike, u: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
        """One latent step ``(mean [B, d], var [B, d])`` for ``x`` [B, d], ``u`` [B, E] (frame-independent)."""
        self._require_fitted()
        return self._model.dynamics(x, u)

    # ------------------------------------------------------------------ persistence

    def save(self, path: str | os.PathLike) -> Path:
        """Write frame, held nodes, ``ee0``, the training starts, geometry and the inner model (its own
        file's bytes, with its class name) to one file, atomically, with a SHA-256 digest over every
        part (:meth:`load` refuses a file whose parts were changed apart). Returns the path.
        The format: :mod:`agents.model.model_file`."""
        self._require_fitted()
        return write_model_file(path, self._model, frame=self._frame, held_nodes=self._held,
                                observation_dim=self._D, control_dim=self._E, side=self._side,
                                ee0_spread=self._ee0_spread, ee0=self._ee0, held_offsets=self._offsets,
                                train_starts=self._starts, edge_mean=self._edge_mean)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device = "cpu") -> ClothModel:
        """Read a file written by :meth:`save`; the loaded model predicts bit-identically.

        Every config field and tensor is checked (type, dtype, shape, range), the parts against
        their digest, and the inner model against the file (its D, E and latent size; its mean
        held edge against the frame: ~0 in the held-edge frame, the training meshes' mean held
        edge in the world frame). The format: :mod:`agents.model.model_file`.

        Raises:
            FileNotFoundError: no file at ``path``.
            TypeError / ValueError: ``device`` is not a device (naming ``device``), checked first.
            ValueError: corrupt, foreign (e.g. a bare CGPDM file) or inconsistent file, or an
                unknown inner class (each message names the file).
        """

        def restore(inner: Any, config: dict[str, Any], tensors: dict[str, torch.Tensor]) -> ClothModel:
            model = cls(inner, frame=config["frame"], held_nodes=config["held_nodes"])
            model._restore(config, tensors)
            return model

        return read_model_file(path, device, restore)

    def _restore(self, config: dict[str, Any], tensors: dict[str, torch.Tensor]) -> None:
        """Take the (already type-checked) file parts after checking them against the inner model."""
        D, E = config["observation_dim"], config["control_dim"]
        check_mesh_dim(D, self._held, "observation_dim")
        if E not in (2, 3):
            raise ValueError(f"control_dim must be 2 or 3, got {E}")
        ee0, offsets = tensors["ee0"].numpy().copy(), tensors["held_offsets"].numpy().copy()
        starts, edge_mean = tensors["train_starts"].numpy().copy(), tensors["edge_mean"].numpy().copy()
        if offsets.shape != (len(self._held), 3):
            raise ValueError(f"held_offsets has shape {offsets.shape}, expected {(len(self._held), 3)}")
        side, spread = config["side"], config["ee0_spread"]
        if not (math.isfinite(side) and side >= 0 and math.isfinite(spread) and spread >= 0):
            raise ValueError(f"side {side!r} and ee0_spread {spread!r} must be finite and >= 0")
        if not np.array_equal(ee0, starts.mean(0)) or \
                spread != float(np.linalg.norm(starts - ee0, axis=1).max()):
            raise ValueError("ee0 / ee0_spread do not match train_starts")
        if len(self._held) == 2 and not np.array_equal(offsets, corner_offsets(offsets, side)):
            raise ValueError(f"held_offsets {offsets.tolist()} are not ∓(side/2, 0, 0) with side = {side}")
        for attr, expected in (("observation_dim", D), ("control_dim", E)):
            value = getattr(self._model, attr, expected)
            if value != expected:
                raise ValueError(f"the inner model has {attr} = {value}, the file says {expected}")
        self._check_inner_frame(D, edge_mean, offsets)
        self._D, self._E, self._ee0, self._offsets = D, E, ee0, offsets
        self._side, self._ee0_spread, self._starts, self._edge_mean = float(side), float(spread), starts, edge_mean
        self._fitted = True

    def _check_inner_frame(self, D: int, edge_mean: np.ndarray, offsets: np.ndarray) -> None:
        """The inner model's training mean (``Y_mean`` [D], if it has one) has its held edge where the
        frame puts it: at 0 (held-edge frame) or at the training meshes' mean held edge (world)."""
        try:
            Y_mean = np.asarray(self._model.Y_mean, dtype=np.float64)
        except Exception:  # an inner model without a training mean: nothing to compare
            return
        if Y_mean.shape != (D,):
            raise ValueError(f"the inner model's Y_mean has shape {Y_mean.shape}, expected ({D},)")
        expected = edge_mean - frame_shift(edge_mean, self._frame)
        found = held_mean(Y_mean, self._held)
        if not np.all(np.abs(found - expected) <= FRAME_TOLERANCE_M):
            raise ValueError(f"the inner model's mean held edge {found.round(4).tolist()} m does not belong to the "
                             f"{self._frame!r} frame of held_nodes {list(self._held)} (expected "
                             f"{expected.round(4).tolist()} m): frame, held_nodes or inner model changed")
        corners = nodes(Y_mean)[list(self._held), 0]
        if len(self._held) == 2 and np.sign(corners[1] - corners[0]) != np.sign(offsets[1, 0] - offsets[0, 0]):
            raise ValueError(f"held_nodes {list(self._held)} are ordered against the inner model's corners "
                             "(held_nodes reordered, or held_offsets flipped)")

    # ------------------------------------------------------------------ internals

    def __repr__(self) -> str:
        return f"ClothModel({type(self._model).__name__}(d={self._model.latent_dim}), frame={self._frame!r})"

    def _require_fitted(self) -> None:
        if not self._fitted:
            raise RuntimeError("the ClothModel is not fitted yet: call fit(Ys, Us) first")

    def _frame_meshes(self, Y: np.ndarray, ee: np.ndarray) -> np.ndarray:
        """World meshes [..., D] and their held edge [..., 3] -> the frame's meshes (:func:`frame_meshes`)."""
        return frame_meshes(Y, ee, self._frame)

    def _place(self, Y_inner: _ArrayT, ee: _ArrayT) -> _ArrayT:
        """Inner-frame meshes [..., D] + held edge [..., 3] -> world meshes, held nodes on ``ee + offsets``
        (numpy or torch, both the same kind)."""
        return place(Y_inner, ee, self._offsets, self._held, self._frame)

    def _zero_held(self, var: _ArrayT) -> _ArrayT:
        return zero_held(var, self._held)

    def _initial_edge(self, ee0: ArrayLike | None, lead: tuple[int, ...]) -> np.ndarray:
        """``ee0`` as [*lead, 3] (default :attr:`ee0`); shape [3] broadcasts."""
        if ee0 is None:
            self._require_fitted()
            if self._ee0_spread > EE0_TOLERANCE_M:
                warnings.warn(f"the training sequences start from different held-edge positions (up to "
                              f"{self._ee0_spread * 1000:.1f} mm from their mean) and no ee0 was given: starting "
                              "from their mean; pass each sequence's own start (e.g. held_edge_of(Y[0]))",
                              stacklevel=4)
            return np.broadcast_to(self._ee0, lead + (3,)).copy()
        ee0 = finite_array(ee0, "ee0")
        if ee0.shape == (3,):
            return np.broadcast_to(ee0, lead + (3,)).copy()
        if ee0.shape != lead + (3,):
            raise ValueError(f"ee0 must have shape [3] or {list(lead + (3,))}, got {list(ee0.shape)}")
        return ee0

    def _check_controls(self, U: ArrayLike, name: str, exact_ndim: int | None = None,
                        min_ndim: int = 2) -> np.ndarray:
        U = finite_array(U, name)
        if (exact_ndim is not None and U.ndim != exact_ndim) or U.ndim < min_ndim:
            shape = "[T, E]" if exact_ndim == 2 else "[B, T, E]" if exact_ndim == 3 else "[..., T, E]"
            raise ValueError(f"{name} must have shape {shape}, got {U.shape}")
        expected = (self._E,) if self._fitted else (2, 3)
        if U.shape[-1] not in expected:
            raise ValueError(f"{name} has E = {U.shape[-1]} columns; expected "
                             + (f"{self._E} (as in training)" if self._fitted else "2 (ΔY, ΔZ) or 3 (ΔX, ΔY, ΔZ)"))
        return U


def check_sequences(Ys: Sequence[ArrayLike], Us: Sequence[ArrayLike], y_name: str = "Ys", u_name: str = "Us",
                    held_nodes: Sequence[int] = HELD_NODES,
                    expect: tuple[int, int] | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Validate P meshes [N_p, D] and controls [N_p − 1 or N_p, E] (E in {2, 3}, D = 3·n_nodes with
    ``held_nodes`` in range; ``expect``: required (D, E)) -> float64 lists; ValueError names the array."""
    held = check_held_nodes(held_nodes)
    if isinstance(Ys, (np.ndarray, torch.Tensor)) and np.ndim(Ys) == 2:
        raise ValueError(f"{y_name} must be a list of [N_p, D] arrays; got one 2-D array (wrap it in a list)")
    if isinstance(Ys, str) or not hasattr(Ys, "__len__") or len(Ys) == 0:
        raise ValueError(f"{y_name} must be a non-empty list of [N_p, D] meshes")
    if isinstance(Us, str) or not hasattr(Us, "__len__") or len(Us) != len(Ys):
        raise ValueError(f"{u_name} must be a list with one control array per sequence ({len(Ys)})")
    D, E = expect if expect is not None else (None, None)
    Y_list, U_list = [], []
    for p, (Y, U) in enumerate(zip(Ys, Us)):
        Y, U = finite_array(Y, f"{y_name}[{p}]"), finite_array(U, f"{u_name}[{p}]")
        if Y.ndim != 2 or Y.shape[0] < 2:
            raise ValueError(f"{y_name}[{p}] must be [N_p ≥ 2, D], got shape {Y.shape}")
        check_mesh_dim(Y.shape[1], held, f"{y_name}[{p}]")
        D = Y.shape[1] if D is None else D
        if Y.shape[1] != D:
            raise ValueError(f"{y_name}[{p}] has D = {Y.shape[1]} columns, expected {D}")
        if U.ndim != 2 or U.shape[0] not in (Y.shape[0] - 1, Y.shape[0]):
            raise ValueError(f"{u_name}[{p}] must be [N_p − 1 or N_p, E] with N_p = {Y.shape[0]}, got {U.shape}")
        if U.shape[1] not in (2, 3):
            raise ValueError(f"{u_name}[{p}] has E = {U.shape[1]}; expected 2 (ΔY, ΔZ) or 3 (ΔX, ΔY, ΔZ)")
        E = U.shape[1] if E is None else E
        if U.shape[1] != E:
            raise ValueError(f"{u_name}[{p}] has E = {U.shape[1]} columns, expected {E}")
        Y_list.append(Y)
        U_list.append(U)
    return Y_list, U_list
