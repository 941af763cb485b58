"""PyBullet cloth held at two corners by kinematic end-effectors (no Gymnasium here)."""

from __future__ import annotations

import os
import shutil
import tempfile
import weakref
from collections.abc import Sequence
from typing import Any, ClassVar, NamedTuple, NoReturn, SupportsIndex

import numpy as np

from cloth_gym.sim.config import ClothConfig
from cloth_gym.sim.mesh import grid_positions, grid_triangles, held_nodes, match_nodes, write_obj
from cloth_gym.sim.quiet import quiet_native_output

with quiet_native_output():  # PyBullet prints its build time on import
    import pybullet as p
    from pybullet_utils import bullet_client

_NODE_MATCH_TOLERANCE = 1e-4  # m; PyBullet stores the OBJ vertices in single precision
_IDENTITY_QUATERNION = (0.0, 0.0, 0.0, 1.0)
_PRIMING_DT = 1e-9  # s; a step this short moves nodes by ~1e-17 m
_EE_MARKER_RADIUS = 0.03  # m, visual only
_EE_MARKER_RGBA = (0.85, 0.2, 0.2, 1.0)
_CLOTH_RGBA = (0.25, 0.45, 0.8, 1.0)
HAND_TRACKING = 0.05  # side lengths a held corner may lag its end-effector before the cloth counts as lost


class BulletHandles(NamedTuple):
    client: bullet_client.BulletClient
    cloth_id: int
    ee_body_ids: tuple[int, int]


class ClothSim:
    """One square cloth in its own DIRECT PyBullet client.

    The held corners (top-row ends) are anchored to two mass-0 end-effector bodies that
    are moved kinematically (``resetBasePositionAndOrientation`` every physics step),
    keeping their distance and orientation. Meshes are [n_nodes, 3] float64 in meters, node
    k in row ``k // n_side`` counted from the free (bottom) edge, column ``k % n_side``
    along +X; Z up, the cloth hangs in the X–Z plane.

    The rest shape is settled once per configuration and process (class-level cache) and
    restored on ``reset()`` by rebuilding the world and placing the nodes there with zero
    velocity, so reset costs a few milliseconds and is bit-for-bit repeatable.
    """

    # config -> (rest mesh [n_nodes, 3] in documented order, the same in PyBullet order as
    # the exact tuple object handed to resetMeshData; see _engine_positions).
    _rest_cache: ClassVar[dict[ClothConfig, tuple[np.ndarray, tuple]]] = {}

    def __init__(self, config: ClothConfig | None = None) -> None:
        if config is None:
            config = ClothConfig()
        if not isinstance(config, ClothConfig):
            raise TypeError(f"config must be a ClothConfig or None, got {type(config).__name__}")
        self.config = config
        self.n_nodes = config.n_nodes
        self.held_nodes: tuple[int, int] = held_nodes(config.n_side)
        half = config.side_length / 2
        self._ee_offsets = np.array([[-half, 0.0, 0.0], [half, 0.0, 0.0]])
        self._initial_ee = np.asarray(config.initial_ee_position, dtype=np.float64)
        self._flat_mesh = grid_positions(config.n_side, config.side_length) + self._initial_ee

        self._workdir = tempfile.mkdtemp(prefix="cloth_sim_")
        self._obj_path = os.path.join(self._workdir, "cloth.obj")
        write_obj(self._obj_path, grid_positions(config.n_side, config.side_length),
                  grid_triangles(config.n_side))
        with quiet_native_output():  # PyBullet prints 'argv[0]=' on every connect
            # A pybullet_utils BulletClient, None once closed. Typed Any: pybullet has no stubs, so
            # the client's methods are Any anyway; the public methods call _require_open first.
            self._client: Any = bullet_client.BulletClient(p.DIRECT)
        self._client_id: int = self._client._client
        self._finalizer = weakref.finalize(self, shutil.rmtree, self._workdir, ignore_errors=True)

        try:
            self._perm = self._engine_node_order()  # documented node k -> PyBullet node perm[k]
            self._rest_mesh, self._rest_engine_positions = self._settled_rest_mesh()
            self.reset()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ public API
    @property
    def rest_mesh(self) -> np.ndarray:
        """[n_nodes, 3] the cloth at rest at reset (held edge at ``initial_ee_position``), m."""
        return self._rest_mesh.copy()

    @property
    def mesh(self) -> np.ndarray:
        """[n_nodes, 3] current node positions in documented order, m (a copy)."""
        return self._mesh.copy()

    @property
    def ee_positions(self) -> np.ndarray:
        """[2, 3] positions of the two end-effectors (held corners), m."""
        return self._ee + self._ee_offsets

    @property
    def ee_position(self) -> np.ndarray:
        """[3] midpoint of the held edge, m."""
        return self._ee.copy()

    @property
    def time(self) -> float:
        """Simulated time since reset, s."""
        return self._n_steps / self.config.control_hz

    @property
    def unstable(self) -> bool:
        """True once a step produced non-finite or exploding nodes, or a cloth that stopped
        following its hands (until the next reset)."""
        return self._unstable

    @property
    def unstable_reason(self) -> str | None:
        """Why the simulation counts as unstable (``None`` while it is sound)."""
        return self._unstable_reason if self._unstable else None

    def reset(self) -> np.ndarray:
        """Back to the settled initial configuration, time 0. Returns the mesh [n_nodes, 3]."""
        self._require_open()
        self._build_world(self._rest_engine_positions)
        self._ee = self._initial_ee.copy()
        self._n_steps = 0
        self._unstable = False
        self._unstable_reason: str | None = None
        self._mesh = self._read_mesh()
        return self._mesh.copy()

    def step(self, delta: np.ndarray) -> np.ndarray:
        """Move both end-effectors by ``delta`` [3] = (ΔX, ΔY, ΔZ) m over one control period.

        The hands move linearly over the ``config.substeps`` physics steps. Returns the
        mesh [n_nodes, 3]; on instability returns the last finite mesh and sets
        ``unstable`` (stepping again then raises RuntimeError until ``reset()``).
        """
        self._require_open()
        if self._unstable:
            raise RuntimeError("the simulation went unstable; call reset() before stepping again")
        delta = _as_delta(delta)
        start = self._ee
        substeps = self.config.substeps
        client = self._client
        swap_steps = self.config.drag_swap_steps
        raw = None
        for i in range(1, substeps + 1):
            ee = start + delta * (i / substeps)
            for body, offset in zip(self._ee_bodies, self._ee_offsets):
                client.resetBasePositionAndOrientation(body, (ee + offset).tolist(), _IDENTITY_QUATERNION)
            client.stepSimulation()
            if swap_steps:
                self._drag_clock += 1
                if self._drag_clock == swap_steps:
                    raw = self._read_raw()
                    self._swap_drag_proxies(raw)
                    raw = raw if i == substeps else None
        self._ee = start + delta
        self._n_steps += 1
        mesh = self._read_mesh() if raw is None else raw[self._perm]
        if self._is_sound(mesh):
            self._mesh = mesh
        else:
            self._unstable = True
        return self._mesh.copy()

    def render(self, width: int = 320, height: int = 240) -> np.ndarray:
        """Offscreen TinyRenderer image of the scene, uint8 [height, width, 3]."""
        self._require_open()
        for name, value in (("width", width), ("height", height)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer number of pixels, got {value!r}")
        length = self.config.side_length
        target = self._initial_ee - np.array([0.0, 0.0, 0.5 * length])
        view = self._client.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=target.tolist(), distance=2.6 * length, yaw=60.0, pitch=-15.0,
            roll=0.0, upAxisIndex=2)
        projection = self._client.computeProjectionMatrixFOV(
            fov=60.0, aspect=width / height, nearVal=0.05, farVal=50.0 * length)
        _, _, rgba, _, _ = self._client.getCameraImage(
            int(width), int(height), viewMatrix=view, projectionMatrix=projection,
            renderer=p.ER_TINY_RENDERER, shadow=0)
        return np.asarray(rgba, dtype=np.uint8).reshape(int(height), int(width), 4)[:, :, :3].copy()

    def close(self) -> None:
        """Free the physics client and temporary files. Safe to call more than once."""
        if self._client is not None:
            self._client.disconnect()
            self._client = None
        self._finalizer()

    @property
    def closed(self) -> bool:
        return self._client is None

    @property
    def bullet_handles(self) -> BulletHandles:
        """Low-level PyBullet handles (client, cloth id, end-effector body ids) for benchmarks
        and debugging; changing the world through them voids this class's guarantees."""
        self._require_open()
        return BulletHandles(self._client, self._cloth, tuple(self._ee_bodies))

    @property
    def client_id(self) -> int:
        """Id of the PyBullet physics client this instance owns (or owned, once closed)."""
        return self._client_id

    def __deepcopy__(self, memo: dict) -> ClothSim:
        raise TypeError("a ClothSim owns a PyBullet client and cannot be copied: build another with "
                        "ClothSim(sim.config), or copy the Gymnasium env (ClothEnv supports deepcopy and pickle)")

    def __reduce_ex__(self, protocol: SupportsIndex) -> NoReturn:
        raise TypeError("a ClothSim owns a PyBullet client and cannot be pickled or copied: build another with "
                        "ClothSim(sim.config), or pickle the Gymnasium env (ClothEnv supports deepcopy and pickle)")

    def __enter__(self) -> ClothSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _require_open(self) -> None:
        if self._client is None:
            raise RuntimeError("this ClothSim is closed")

    def _settled_rest_mesh(self) -> tuple[np.ndarray, tuple]:
        """Hang the cloth still until it stops moving (once per config and process).

        Starts from a slightly bowed shape and steps with the hands still until no node
        moves more than ``settle_tolerance`` over one control period, or for ``settle_time``
        (rounded to physics steps).
        """
        cached = self._rest_cache.get(self.config)
        if cached is not None:
            return cached
        cfg = self.config
        start = self._bowed_mesh() if cfg.settle_time > 0 else self._flat_mesh
        self._build_world(self._engine_positions(start))
        previous = rest = self._read_mesh()
        remaining = int(round(cfg.settle_time * cfg.physics_hz))  # physics steps
        while remaining > 0:
            chunk = min(cfg.substeps, remaining)  # check once per control period
            for _ in range(chunk):
                self._client.stepSimulation()
            remaining -= chunk
            rest = self._read_mesh()
            if not self._is_sound(rest, ee=self._initial_ee):
                raise RuntimeError(
                    f"the cloth went unstable while settling ({self._unstable_reason}); this configuration "
                    f"is not simulable: {cfg}")
            motion = np.abs(rest - previous).max()
            previous = rest
            if motion < cfg.settle_tolerance:
                break
        rest.setflags(write=False)
        self._rest_cache[cfg] = (rest, self._engine_positions(rest))
        return self._rest_cache[cfg]

    def _bowed_mesh(self) -> np.ndarray:
        """Flat cloth with a small Y bow growing towards the free edge (corners and top row at Y = 0)."""
        local = self._flat_mesh - self._initial_ee
        depth = -local[:, 2] / self.config.side_length
        bow = self.config.initial_bow * depth * np.cos(np.pi * local[:, 0] / self.config.side_length)
        return self._flat_mesh + np.stack([np.zeros_like(bow), bow, np.zeros_like(bow)], axis=1)

    def _build_world(self, engine_positions: tuple | None) -> None:
        """Fresh deformable world: cloth with nodes at ``engine_positions`` (PyBullet order,
        from ``_engine_positions``), zero velocity, corners anchored to the end-effectors at
        the initial position. ``None``: only load the flat cloth (no anchors)."""
        cfg, client = self.config, self._client
        client.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD)
        client.setGravity(0.0, 0.0, -cfg.gravity)
        client.setTimeStep(cfg.physics_dt)
        # File caching off: PyBullet's cache is process-wide and would keep every
        # instance's (uniquely named) OBJ forever, ~6 KiB per ClothSim.
        client.setPhysicsEngineParameter(
            numSolverIterations=cfg.solver_iterations, numSubSteps=0, deterministicOverlappingPairs=1,
            enableFileCaching=0)
        self._cloth = client.loadSoftBody(
            self._obj_path,
            basePosition=self._initial_ee.tolist(),
            baseOrientation=_IDENTITY_QUATERNION,
            scale=1.0,
            mass=cfg.mass,
            useMassSpring=1,
            useBendingSprings=int(cfg.bending_stiffness > 0),
            useNeoHookean=0,
            springElasticStiffness=cfg.elastic_stiffness,
            springDampingStiffness=cfg.damping_stiffness,
            springDampingAllDirections=int(cfg.damping_all_directions),
            springBendingStiffness=cfg.bending_stiffness,
            useSelfCollision=int(cfg.use_self_collision),
            useFaceContact=int(cfg.use_face_contact),
            frictionCoeff=cfg.friction,
            collisionMargin=cfg.collision_margin,
        )
        client.changeDynamics(self._cloth, -1, activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING)
        client.changeVisualShape(self._cloth, -1, rgbaColor=_CLOTH_RGBA, flags=p.VISUAL_SHAPE_DOUBLE_SIDED)
        if engine_positions is None:
            return
        # PyBullet fixes the links' rest lengths from the node positions at the first step,
        # so take one negligible step while the cloth is still flat, then place the nodes.
        client.setTimeStep(_PRIMING_DT)
        client.stepSimulation()
        client.setTimeStep(cfg.physics_dt)
        client.resetMeshData(self._cloth, engine_positions)

        marker = client.createVisualShape(p.GEOM_SPHERE, radius=_EE_MARKER_RADIUS, rgbaColor=_EE_MARKER_RGBA)
        self._ee_bodies = []
        for node, offset in zip(self.held_nodes, self._ee_offsets):
            body = client.createMultiBody(
                baseMass=0.0, baseVisualShapeIndex=marker,
                basePosition=(self._initial_ee + offset).tolist())
            client.createSoftBodyAnchor(self._cloth, int(self._perm[node]), body, -1)
            self._ee_bodies.append(body)
        self._add_drag_proxies(engine_positions)

    def _add_drag_proxies(self, engine_positions: tuple) -> None:
        """Anchor a velocity-zeroed rigid point mass to each drag node (see :class:`ClothConfig`).

        The proxy has no collision shape (nothing to collide, half the reset time of a collision-
        filtered sphere, identical motion) and starts at its node with zero velocity; ``linearDamping = 1`` makes Bullet
        scale its velocity by ``(1 − 1)^dt = 0`` before every solve, so the two-way anchor
        takes the fraction ``m_p / (m_n + m_p)`` of the node's momentum each physics step.
        """
        cfg, client = self.config, self._client
        self._drag_proxies: list[list[int]] = []  # [proxy body id, anchor id] per drag node
        self._drag_set, self._drag_clock = 0, 0
        if not cfg.drag_node_indices:
            return
        for node in cfg.drag_node_indices:
            engine_node = int(self._perm[node])
            self._drag_proxies.append(self._new_drag_proxy(cfg.proxy_mass, engine_positions[engine_node]))
            self._drag_proxies[-1].append(client.createSoftBodyAnchor(self._cloth, engine_node,
                                                                      self._drag_proxies[-1][0], -1))

    def _new_drag_proxy(self, mass: float, position: Sequence[float]) -> list[int]:
        client = self._client
        proxy = client.createMultiBody(
            baseMass=mass, baseCollisionShapeIndex=-1, basePosition=position, useMaximalCoordinates=1)
        client.changeDynamics(proxy, -1, linearDamping=1.0, angularDamping=1.0,
                              activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING)
        return [proxy]

    def _swap_drag_proxies(self, raw: np.ndarray) -> None:
        """``drag_nodes="alternating"``: move the proxies to the other sublattice. Each proxy lets
        go of its node, is placed on its new node (engine positions ``raw``) and anchored there;
        proxies are added or removed where the two sets differ in size (odd ``n_side``)."""
        cfg, client = self.config, self._client
        self._drag_set = 1 - self._drag_set
        self._drag_clock = 0
        nodes, mass = cfg.drag_node_sets[self._drag_set], cfg.proxy_masses[self._drag_set]
        for entry in self._drag_proxies:
            client.removeConstraint(entry[1])
        while len(self._drag_proxies) > len(nodes):
            client.removeBody(self._drag_proxies.pop()[0])
        while len(self._drag_proxies) < len(nodes):
            self._drag_proxies.append(self._new_drag_proxy(mass, raw[int(self._perm[nodes[0]])].tolist()) + [-1])
        resize = cfg.proxy_masses[0] != cfg.proxy_masses[1]
        for entry, node in zip(self._drag_proxies, nodes):
            engine_node = int(self._perm[node])
            client.resetBasePositionAndOrientation(entry[0], raw[engine_node].tolist(), _IDENTITY_QUATERNION)
            if resize:
                client.changeDynamics(entry[0], -1, mass=mass)
            entry[1] = client.createSoftBodyAnchor(self._cloth, engine_node, entry[0], -1)

    def _engine_positions(self, mesh: np.ndarray) -> tuple:
        """``mesh`` [n_nodes, 3] (documented order) as a tuple of rows in PyBullet's node order.

        PyBullet 3.2.7's resetMeshData leaks a reference to its argument and to every row, so
        each distinct argument would be leaked (~10 KiB); resets therefore reuse one cached
        object per configuration.
        """
        raw = np.empty_like(mesh)
        raw[self._perm] = mesh
        return tuple(tuple(row) for row in raw.tolist())

    def _engine_node_order(self) -> np.ndarray:
        """Map documented nodes to PyBullet nodes by position on a freshly loaded flat cloth."""
        self._build_world(None)
        return match_nodes(self._read_raw(), self._flat_mesh, _NODE_MATCH_TOLERANCE)

    def _read_raw(self) -> np.ndarray:
        _, positions = self._client.getMeshData(self._cloth, -1, flags=p.MESH_DATA_SIMULATION_MESH)
        return np.asarray(positions, dtype=np.float64)

    def _read_mesh(self) -> np.ndarray:
        return self._read_raw()[self._perm]

    def _is_sound(self, mesh: np.ndarray, ee: np.ndarray | None = None) -> bool:
        """Whether ``mesh`` is a cloth still held by its hands; else records :attr:`unstable_reason`.

        Unsound: a non-finite coordinate, a node farther than ``instability_distance`` side
        lengths from the held edge, or a held corner more than ``HAND_TRACKING`` side lengths
        from its end-effector (the cloth stopped following its hands: PyBullet's anchors gave
        way, e.g. for extreme mass or stiffness ratios; sound cloth tracks within ~1 mm).
        """
        centre = self._ee if ee is None else ee
        length = self.config.side_length
        if mesh.shape != (self.n_nodes, 3) or not np.isfinite(mesh).all():
            self._unstable_reason = "non-finite node positions"
            return False
        reach = np.sqrt(((mesh - centre) ** 2).sum(axis=1)).max()
        if reach > self.config.instability_distance * length:
            self._unstable_reason = f"a node is {reach / length:.3g} side lengths from the hands"
            return False
        slip = np.linalg.norm(mesh[list(self.held_nodes)] - (centre + self._ee_offsets), axis=1).max()
        if slip > HAND_TRACKING * length:
            self._unstable_reason = f"a held corner is {slip:.3g} m from its end-effector"
            return False
        return True


def _as_delta(delta: object) -> np.ndarray:
    try:
        array = np.asarray(delta, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"delta must be a numeric array of shape (3,) in meters, got {delta!r}") from error
    if array.shape != (3,):
        raise ValueError(f"delta must have shape (3,) = (ΔX, ΔY, ΔZ) in meters, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"delta must be finite, got {array.tolist()}")
    return array
