"""All cloth and simulation parameters in one frozen, validated dataclass."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import Any

from cloth_gym.sim.mesh import held_nodes
from cloth_gym.utils import as_real_array

_SUBSTEP_TOLERANCE = 1e-9
DRAG_NODE_CHOICES = ("checkerboard", "all", "alternating")
# drag_nodes="alternating": the proxies change sublattice this many times per simulated second.
DRAG_SWAP_HZ = 10.0
# Physics rates at which the drag proxies were measured stable (10 × 300 random steps at the
# action bound) with a rate-independent response; see scripts/calibrate_cloth.py --rates.
DRAG_PHYSICS_HZ = (600.0, 2400.0)
MAX_COORDINATE = 1e3  # m, for initial_ee_position
# Documented range of every numeric field: (low, high, low end open). Outside these, PyBullet
# crashes (mass = 1e300 segfaults), hangs (millions of substeps or solver iterations per step)
# or is not a cloth any more; inside, a numerically failing cloth is caught by ClothSim
# (``unstable``) instead of crashing.
FIELD_RANGES: dict[str, tuple[float, float, bool]] = {
    "n_side": (2, 16, False),  # nodes per side
    "solver_iterations": (1, 500, False),
    "side_length": (0.05, 10.0, False),  # m
    "mass": (1e-3, 100.0, False),  # kg
    "elastic_stiffness": (0.0, 1e5, True),  # N/m
    "damping_stiffness": (0.0, 100.0, False),  # N·s/m
    "bending_stiffness": (0.0, 1e5, False),  # N/m
    "air_drag": (0.0, 100.0, False),  # s⁻¹
    "friction": (0.0, 10.0, False),
    "collision_margin": (1e-4, 1.0, False),  # m
    "physics_hz": (240.0, 4800.0, False),  # Hz
    "control_hz": (1.0, 240.0, False),  # Hz
    "gravity": (0.0, 100.0, False),  # m/s²
    "initial_bow": (-10.0, 10.0, False),  # m (also |bow| <= side_length / 2)
    "settle_time": (0.0, 120.0, False),  # s of simulated time
    "settle_tolerance": (1e-9, 1.0, False),  # m (also <= side_length / 10)
    "instability_distance": (1.5, 100.0, True),  # side lengths; a sound cloth reaches ~1.12
}
# Stability of PyBullet's explicit spring integration, and a bound on the work of one env step;
# see ClothConfig.stiffness_number. The defaults: 0.415, 7e-4, 1920.
MAX_STIFFNESS_NUMBER = 0.55
MAX_DAMPING_NUMBER = 2.0
MAX_WORK_PER_CONTROL_STEP = 40_000
# A proxy that removes more than this fraction of its node's velocity per physics step is an
# overdamped constraint, not a drag: the linear-drag model stops holding.
MAX_DRAG_FRACTION = 0.25


@dataclass(frozen=True)
class ClothConfig:
    """Cloth, physics and control parameters (SI units). Invalid values raise ValueError.

    The cloth is a PyBullet mass-spring deformable built from a triangulated square grid
    (structural + diagonal shear links, plus bending links two nodes apart). Its top-row
    ends are anchored to two kinematic end-effector bodies.

    Why the defaults: PyBullet's mass-spring forces are explicit in the elastic part, so
    stability depends on the ratios stiffness/mass and on the physics rate. At 600 Hz,
    0.3 kg, elastic 500 and bending 200 N/m keep stretch small (99th percentile of edge
    strain ≈ 2 % under the oscillation law) with a 1.5× stability margin in either
    stiffness (550 N/m already fails at 480 Hz).

    Air drag: PyBullet's deformable world has no drag term and ignores external forces on
    nodes, so the drag is built from rigid *proxies*: a tiny dynamic sphere anchored
    two-way to a free node (``createSoftBodyAnchor``), whose velocity PyBullet zeroes before
    every solve (``linearDamping = 1``). Each physics step the node then loses the fraction
    ``m_p / (m_n + m_p)`` of its velocity relative to still air: a linear drag
    ``c = m_p·m_n / ((m_n + m_p)·dt)``. The proxy mass ``m_p`` is computed from the wanted
    ``c`` and ``dt`` (:attr:`proxy_mass`), so the drag does not depend on the physics rate.
    ``air_drag = 7.5 s⁻¹`` matches the response of the authors' cloth to the paper's
    oscillation law within ±15 % (``scripts/calibrate_cloth.py``, 30 trajectories per range:
    worst 10 %). The proxies sit on every other node (checkerboard), which leaves modes in
    which only the other nodes move undamped: a small spring damping of 0.002 N·s/m stops
    them ringing (largest node speed 3 s after the hands stop 0.06–0.08 → 0.010 m/s) and
    changes the swing by < 4 %. ``air_drag = 0`` with ``damping_stiffness = 0.012`` is the
    earlier undamped cloth, bit for bit. PyBullet's spring damping costs a sizeable share
    of the step rate (docs/simulator.md); ``drag_nodes="alternating"`` with
    ``damping_stiffness=0`` damps those modes instead by moving the proxies between the two
    sublattices (see ``drag_nodes``).

    Attributes:
        n_side: nodes per side (``n_side**2`` nodes), >= 2.
        side_length: side of the square cloth, m.
        mass: total cloth mass, kg (spread evenly over the nodes by PyBullet).
        elastic_stiffness: spring elastic stiffness of every link, N/m.
        damping_stiffness: spring damping coefficient, N·s/m (damping of the *relative*
            velocity of linked nodes; no absolute damping).
        damping_all_directions: damp the full relative velocity of linked nodes (True) or
            only its component along the link (False). Full damping is what lets the cloth
            come to rest and keeps the explicit elastic forces stable at 240 Hz.
        bending_stiffness: stiffness of the bending links, N/m; 0 disables them.
        air_drag: linear air drag of the free nodes against still air, as a rate, s⁻¹: the
            drag force on a free node of mass ``m_n = mass/n_nodes`` moving at ``v`` is
            ``−air_drag·m_n·v`` (N), so without other forces its velocity decays as
            ``exp(−air_drag·t)``. Per node that is the coefficient
            :attr:`drag_coefficient` = ``air_drag·mass/n_nodes`` N·s/m. 0: no drag, no proxies.
        drag_nodes: which free nodes carry drag proxies: ``"checkerboard"`` (those with even
            row + column; each carries the drag of two nodes, so the total is unchanged;
            30 % faster than ``"all"`` with the same response), ``"all"``, or
            ``"alternating"``: the checkerboard at reset, then the proxies move to the other
            sublattice (odd row + column) and back every ``1/DRAG_SWAP_HZ`` = 0.1 s of
            simulated time (counted in physics steps, during :meth:`ClothSim.step`; the rest
            shape settles with the first set), so every free node carries the drag of two
            nodes half of the time and no mode is left undamped: the cost of the checkerboard
            (plus one re-anchoring per swap) without spring damping. Each set carries the drag
            of all ``n_nodes − 2`` free nodes (:attr:`drag_node_sets`, :attr:`proxy_masses`).
        friction: contact friction coefficient (only matters if something touches the cloth).
        collision_margin: contact margin of the cloth, m.
        use_self_collision: let the cloth collide with itself (slower).
        use_face_contact: use triangle faces (not only nodes) for contacts.
        physics_hz: physics rate, Hz, >= 240.
        control_hz: control rate, Hz; ``physics_hz / control_hz`` must be an integer.
        solver_iterations: constraint-solver iterations per physics step (anchors, contacts).
        gravity: gravitational acceleration along −Z, m/s².
        initial_ee_position: midpoint of the held (top) edge at reset, m.
        initial_bow: Y offset, m, of the free-edge centre in the shape the cloth starts
            settling from; breaks the X–Z symmetry so the cloth settles into its natural,
            gently buckled rest shape instead of an unstable perfectly flat one.
        settle_time: longest simulated time, s, the cloth hangs still before time 0 to reach
            rest; 0 skips settling (the cloth then starts flat and unsettled).
        settle_tolerance: settling stops once no node moves more than this over one
            control period, m.
        instability_distance: a node farther than this many side lengths from the held-edge
            midpoint (or any non-finite coordinate) marks the simulation unstable.
    """

    n_side: int = 8
    side_length: float = 1.0
    mass: float = 0.3
    elastic_stiffness: float = 500.0
    damping_stiffness: float = 0.002
    damping_all_directions: bool = True
    bending_stiffness: float = 200.0
    air_drag: float = 7.5
    drag_nodes: str = "checkerboard"
    friction: float = 0.5
    collision_margin: float = 0.02
    use_self_collision: bool = False
    use_face_contact: bool = False
    physics_hz: float = 600.0
    control_hz: float = 20.0
    solver_iterations: int = 50
    gravity: float = 9.81
    initial_ee_position: tuple[float, float, float] = (0.0, 0.0, 1.5)
    initial_bow: float = 0.05
    settle_time: float = 20.0
    settle_tolerance: float = 1e-5
    instability_distance: float = 3.0

    def __post_init__(self) -> None:
        if isinstance(self.initial_ee_position, (list, tuple)):
            # A list would make the frozen config unhashable; store floats in a tuple. Strings,
            # booleans and complex values are refused (as_real_array), never converted.
            position = as_real_array(self.initial_ee_position, "initial_ee_position",
                                     f"3 finite coordinates within ±{MAX_COORDINATE:g} m")
            coerced = tuple(float(v) for v in position) if position.ndim == 1 else self.initial_ee_position
            object.__setattr__(self, "initial_ee_position", coerced)
        self.validate()

    @property
    def substeps(self) -> int:
        """Physics steps per control step, ``physics_hz / control_hz``."""
        return int(round(self.physics_hz / self.control_hz))

    @property
    def physics_dt(self) -> float:
        """Physics time step, s."""
        return 1.0 / self.physics_hz

    @property
    def control_dt(self) -> float:
        """Control period, s."""
        return 1.0 / self.control_hz

    @property
    def n_nodes(self) -> int:
        return self.n_side * self.n_side

    @property
    def node_mass(self) -> float:
        """Mass of one node, kg (PyBullet spreads ``mass`` evenly over the nodes)."""
        return self.mass / self.n_nodes

    @property
    def drag_coefficient(self) -> float:
        """Linear drag coefficient of one free node, N·s/m (``air_drag · node_mass``)."""
        return self.air_drag * self.node_mass

    @property
    def drag_node_indices(self) -> tuple[int, ...]:
        """Documented indices of the nodes that carry a drag proxy (at reset for
        ``drag_nodes="alternating"``; empty without drag)."""
        return self.drag_node_sets[0] if self.drag_node_sets else ()

    @property
    def drag_node_sets(self) -> tuple[tuple[int, ...], ...]:
        """The sets of nodes that carry the proxies in turn: one set, or for
        ``drag_nodes="alternating"`` the two checkerboard sublattices, even row + column first
        (empty without drag)."""
        if self.air_drag == 0:
            return ()
        held = held_nodes(self.n_side)
        free = [k for k in range(self.n_nodes) if k not in held]
        if self.drag_nodes == "all":
            return (tuple(free),)
        parity = [tuple(k for k in free if (k // self.n_side + k % self.n_side) % 2 == p) for p in (0, 1)]
        return tuple(parity) if self.drag_nodes == "alternating" else (parity[0],)

    @property
    def drag_fraction(self) -> float:
        """Fraction of a proxy node's velocity removed per physics step (0 without drag; the
        largest of the two sets for ``drag_nodes="alternating"``)."""
        sets = self.drag_node_sets
        if not sets:
            return 0.0
        return max(self._lumped_fraction(len(nodes)) for nodes in sets)

    def _lumped_fraction(self, proxies: int) -> float:
        lumped = self.drag_coefficient * (self.n_nodes - 2) / proxies  # N·s/m on each proxy node
        return lumped * self.physics_dt / self.node_mass

    @property
    def proxy_mass(self) -> float:
        """Mass of each drag proxy, kg: ``m_p = f·m_n / (1 − f)`` for the fraction ``f`` =
        :attr:`drag_fraction`, i.e. ``c = m_p·m_n / ((m_n + m_p)·dt)`` (0 without drag). For
        ``drag_nodes="alternating"`` the mass of the set at reset (see :attr:`proxy_masses`)."""
        if self.drag_nodes == "alternating" and self.air_drag != 0:
            return self.proxy_masses[0]
        f = self.drag_fraction
        return f * self.node_mass / (1.0 - f)

    @property
    def proxy_masses(self) -> tuple[float, ...]:
        """Proxy mass, kg, for each of :attr:`drag_node_sets` (the sets differ in size, and so in
        proxy mass, for ``drag_nodes="alternating"`` with an odd ``n_side``)."""
        if self.drag_nodes != "alternating":
            return tuple(self.proxy_mass for _ in self.drag_node_sets)
        fractions = (self._lumped_fraction(len(nodes)) for nodes in self.drag_node_sets)
        return tuple(f * self.node_mass / (1.0 - f) for f in fractions)

    @property
    def drag_swap_steps(self) -> int:
        """Physics steps between two swaps of the proxies' sublattice (``drag_nodes="alternating"``),
        ``round(physics_hz / DRAG_SWAP_HZ)``; 0 for the other layouts and without drag."""
        if self.drag_nodes != "alternating" or self.air_drag == 0:
            return 0
        return max(1, int(round(self.physics_hz / DRAG_SWAP_HZ)))

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field (types, then :data:`FIELD_RANGES`)."""
        for name in ("n_side", "solver_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ValueError(f"{name} must be an integer, got {value!r}")
        for name in FIELD_RANGES:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not _finite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
            _check_range(name, value, *FIELD_RANGES[name])
        if abs(self.initial_bow) > 0.5 * self.side_length:
            raise ValueError(f"initial_bow must be within ±side_length/2 = ±{0.5 * self.side_length:g} m, "
                             f"got {self.initial_bow!r}")
        if self.settle_tolerance > 0.1 * self.side_length:
            raise ValueError(f"settle_tolerance must be <= side_length/10 = {0.1 * self.side_length:g} m, "
                             f"got {self.settle_tolerance!r}")
        ratio = self.physics_hz / self.control_hz
        if ratio < 1 or abs(ratio - round(ratio)) > _SUBSTEP_TOLERANCE * ratio:
            raise ValueError(
                f"physics_hz / control_hz must be an integer number of substeps, got "
                f"physics_hz={self.physics_hz!r}, control_hz={self.control_hz!r} (ratio {ratio:g})"
            )
        self._validate_drag()
        self._validate_simulable()
        for name in ("damping_all_directions", "use_self_collision", "use_face_contact"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        position = self.initial_ee_position
        if (not isinstance(position, tuple) or len(position) != 3
                or not all(isinstance(v, float) and math.isfinite(v) and abs(v) <= MAX_COORDINATE
                           for v in position)):
            raise ValueError(
                f"initial_ee_position must be 3 finite coordinates within ±{MAX_COORDINATE:g} m, got {position!r}"
            )

    @property
    def stiffness_number(self) -> float:
        """``(elastic_stiffness + bending_stiffness)·dt² / node_mass``: PyBullet integrates the
        spring forces explicitly, which diverges above ≈ 0.6 (measured: 0.593 stable, 0.622
        blows up while settling, whichever of stiffness, mass, nodes or rate is changed)."""
        return (self.elastic_stiffness + self.bending_stiffness) * self.physics_dt ** 2 / self.node_mass

    @property
    def damping_number(self) -> float:
        """``damping_stiffness·dt / node_mass`` (measured stable up to 1.8)."""
        return self.damping_stiffness * self.physics_dt / self.node_mass

    @property
    def work_per_control_step(self) -> int:
        """Node updates per control step, ``substeps · n_nodes`` (the cost of one env step)."""
        return self.substeps * self.n_nodes

    def _validate_simulable(self) -> None:
        """Combinations of in-range fields that PyBullet cannot simulate, or only for hours."""
        fields = "elastic_stiffness, bending_stiffness, mass, n_side, physics_hz"
        if self.stiffness_number > MAX_STIFFNESS_NUMBER:
            raise ValueError(
                f"{fields}: (elastic + bending stiffness)·dt²/node mass = {self.stiffness_number:.3g} exceeds "
                f"{MAX_STIFFNESS_NUMBER} (the explicit spring integration diverges): soften the springs, "
                f"add mass, use fewer nodes or raise physics_hz")
        if self.damping_number > MAX_DAMPING_NUMBER:
            raise ValueError(
                f"damping_stiffness, mass, n_side, physics_hz: damping_stiffness·dt/node mass = "
                f"{self.damping_number:.3g} exceeds {MAX_DAMPING_NUMBER}")
        if self.work_per_control_step > MAX_WORK_PER_CONTROL_STEP:
            raise ValueError(
                f"physics_hz, control_hz, n_side: {self.substeps} substeps × {self.n_nodes} nodes = "
                f"{self.work_per_control_step} node updates per control step exceeds "
                f"{MAX_WORK_PER_CONTROL_STEP} (one step would take seconds)")

    def _validate_drag(self) -> None:
        if self.drag_nodes not in DRAG_NODE_CHOICES:
            raise ValueError(f"drag_nodes must be one of {DRAG_NODE_CHOICES}, got {self.drag_nodes!r}")
        if self.air_drag == 0:
            return
        if not DRAG_PHYSICS_HZ[0] <= self.physics_hz <= DRAG_PHYSICS_HZ[1]:
            raise ValueError(
                f"air_drag > 0 needs physics_hz in [{DRAG_PHYSICS_HZ[0]:g}, {DRAG_PHYSICS_HZ[1]:g}] Hz (the drag "
                f"proxies are unstable or untested outside), got physics_hz={self.physics_hz!r} with "
                f"air_drag={self.air_drag!r}")
        if self.drag_fraction > MAX_DRAG_FRACTION:
            raise ValueError(
                f"air_drag={self.air_drag!r} s⁻¹ at physics_hz={self.physics_hz!r} would remove "
                f"{100 * self.drag_fraction:.0f} % of a proxy node's velocity per physics step (at most "
                f"{100 * MAX_DRAG_FRACTION:.0f} %): lower air_drag or raise physics_hz")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def _finite(value: numbers.Real) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


def _check_range(name: str, value: Any, low: float, high: float, low_open: bool) -> None:
    below = value <= low if low_open else value < low
    if below or value > high:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} must be in {bracket}{low:g}, {high:g}], got {value!r}")
