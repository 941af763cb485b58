"""All cloth and simulation parameters in one frozen, validated dataclass."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields

_SUBSTEP_TOLERANCE = 1e-9


@dataclass(frozen=True)
class ClothConfig:
    """Cloth, physics and control parameters (SI units). Invalid values raise ValueError.

    The cloth is a PyBullet mass-spring deformable built from a triangulated square grid
    (structural + diagonal shear links, plus bending links two nodes apart). Its top-row
    ends are anchored to two kinematic end-effector bodies.

    Why the defaults: PyBullet's mass-spring forces are explicit in the elastic part and
    its only dissipation is spring damping (no air drag), so stability and behaviour depend
    on the ratios stiffness/mass and damping/mass and on the physics rate. At 600 Hz,
    0.3 kg, elastic 500 and bending 200 N/m keep stretch small (99th percentile of edge
    strain ≈ 2 % under the oscillation law) with a 1.5× stability margin in either
    stiffness (550 N/m already fails at 480 Hz). Damping 0.012 N·s/m in all directions is
    the compromise between swinging up like the authors' cloth (smaller damping) and coming
    to rest within a few seconds once the hands stop (larger damping); it is 2× above the
    damping at which the cloth still stays stable. ``scripts/calibrate_cloth.py`` compares
    the response with the authors' data.

    Attributes:
        n_side: nodes per side (``n_side**2`` nodes), >= 2.
        side_length: side of the square cloth, m.
        mass: total cloth mass, kg (spread evenly over the nodes by PyBullet).
        elastic_stiffness: spring elastic stiffness of every link, N/m.
        damping_stiffness: spring damping coefficient, N·s/m.
        damping_all_directions: damp the full relative velocity of linked nodes (True) or
            only its component along the link (False). Full damping is what lets the cloth
            come to rest and keeps the explicit elastic forces stable at 240 Hz.
        bending_stiffness: stiffness of the bending links, N/m; 0 disables them.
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
    damping_stiffness: float = 0.012
    damping_all_directions: bool = True
    bending_stiffness: float = 200.0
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
            # A list would make the frozen config unhashable; store floats in a tuple.
            try:
                coerced = tuple(float(v) for v in self.initial_ee_position)
            except (TypeError, ValueError):
                coerced = self.initial_ee_position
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

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        _check_int(self, "n_side", minimum=2)
        _check_int(self, "solver_iterations", minimum=1)
        for name in ("side_length", "mass", "elastic_stiffness", "collision_margin",
                     "control_hz", "settle_tolerance"):
            _check_float(self, name, positive=True)
        for name in ("damping_stiffness", "bending_stiffness", "friction", "gravity", "settle_time"):
            _check_float(self, name, positive=False)
        _check_float(self, "initial_bow", positive=False, allow_negative=True)
        _check_float(self, "physics_hz", positive=True)
        if self.physics_hz < 240:
            raise ValueError(f"physics_hz must be >= 240 Hz, got {self.physics_hz!r}")
        ratio = self.physics_hz / self.control_hz
        if ratio < 1 or abs(ratio - round(ratio)) > _SUBSTEP_TOLERANCE * ratio:
            raise ValueError(
                f"physics_hz / control_hz must be an integer number of substeps, got "
                f"physics_hz={self.physics_hz!r}, control_hz={self.control_hz!r} (ratio {ratio:g})"
            )
        _check_float(self, "instability_distance", positive=True)
        if self.instability_distance <= 1.5:
            raise ValueError(
                "instability_distance must exceed 1.5 side lengths (a sound cloth reaches "
                f"~1.12), got {self.instability_distance!r}"
            )
        for name in ("damping_all_directions", "use_self_collision", "use_face_contact"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        position = self.initial_ee_position
        if (not isinstance(position, tuple) or len(position) != 3
                or not all(isinstance(v, float) and math.isfinite(v) for v in position)):
            raise ValueError(
                f"initial_ee_position must be 3 finite coordinates in meters, got {position!r}"
            )

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def _check_int(config: ClothConfig, name: str, minimum: int) -> None:
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _check_float(config: ClothConfig, name: str, positive: bool, allow_negative: bool = False) -> None:
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if not positive and not allow_negative and value < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
