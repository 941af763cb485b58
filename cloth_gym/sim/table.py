"""A :class:`ClothSim` with a rigid table in the world (no Gymnasium, no task here).

The table is a static PyBullet box (mass 0) added to the deformable world at every reset, after
the cloth and its hands; the cloth collides with it (node contacts, ``ClothConfig.collision_margin``)
with the cloth's friction: PyBullet multiplies the cloth's ``frictionCoeff`` by the rigid body's
lateral friction, which is set to 1, so the contact friction is ``ClothConfig.friction``.
The rest shape is the table-free one (the table must clear the hanging cloth, checked at
construction), so the settled rest mesh is shared with :class:`ClothSim` of the same config.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloth_gym.sim.cloth import ClothSim
from cloth_gym.sim.config import ClothConfig
from cloth_gym.sim.quiet import quiet_native_output
from cloth_gym.utils import as_real_array, check_real

with quiet_native_output():
    import pybullet as p

_IDENTITY_QUATERNION = (0.0, 0.0, 0.0, 1.0)
_TABLE_RGBA = (0.55, 0.4, 0.25, 1.0)


@dataclass(frozen=True)
class Table:
    """An axis-aligned box: ``low`` and ``high`` corners (X, Y, Z), m; its top face is at ``high[2]``.

    ``friction``: the box's lateral friction (multiplied by the cloth's, see the module docstring).
    """

    low: tuple[float, float, float]
    high: tuple[float, float, float]
    friction: float = 1.0

    def __post_init__(self) -> None:
        form = "3 finite coordinates (X, Y, Z) in m"
        low = as_real_array(self.low, "low", form)
        high = as_real_array(self.high, "high", form)
        if low.shape != (3,) or high.shape != (3,):
            raise ValueError(f"low and high must each be {form}, got {self.low!r} and {self.high!r}")
        if np.any(high <= low):
            raise ValueError(f"the table's high corner {high.tolist()} must exceed its low corner {low.tolist()} "
                             "on every axis")
        object.__setattr__(self, "low", tuple(float(v) for v in low))
        object.__setattr__(self, "high", tuple(float(v) for v in high))
        object.__setattr__(self, "friction", check_real(self.friction, "friction", "a finite number >= 0",
                                                        minimum=0.0))

    @property
    def top(self) -> float:
        """Z of the top face, m."""
        return self.high[2]

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance [n] (m) of points [n, 3] from the box (0 inside or on it)."""
        below = np.maximum(np.asarray(self.low) - points, 0.0)
        above = np.maximum(points - np.asarray(self.high), 0.0)
        return np.linalg.norm(below + above, axis=-1)


class TableClothSim(ClothSim):
    """:class:`ClothSim` with ``table`` in the world; the same API, meshes and guarantees.

    Raises ValueError if the table comes within two collision margins of the rest mesh (it must
    not touch the cloth at reset, so that the shared table-free rest shape is the true one).
    ``table_id`` is the box's PyBullet body id (valid until the next reset).
    """

    def __init__(self, config: ClothConfig | None = None, table: Table | None = None) -> None:
        if not isinstance(table, Table):
            raise TypeError(f"table must be a Table, got {type(table).__name__}")
        self.table = table
        self.table_id = -1
        super().__init__(config)
        gap = float(table.clearance(self.rest_mesh).min())
        if gap <= 2 * self.config.collision_margin:
            self.close()
            raise ValueError(f"the table comes within {gap:.3g} m of the hanging cloth at rest; it must clear it by "
                             f"more than two collision margins ({2 * self.config.collision_margin:g} m)")

    def reset(self) -> np.ndarray:
        """Back to the settled initial configuration with the table in place, time 0; the mesh [n_nodes, 3]."""
        mesh = super().reset()
        client = self._client
        low, high = np.asarray(self.table.low), np.asarray(self.table.high)
        half = ((high - low) / 2).tolist()
        shape = client.createCollisionShape(p.GEOM_BOX, halfExtents=half)
        visual = client.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=_TABLE_RGBA)
        self.table_id = client.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual,
            basePosition=((low + high) / 2).tolist(), baseOrientation=_IDENTITY_QUATERNION)
        client.changeDynamics(self.table_id, -1, lateralFriction=self.table.friction, restitution=0.0)
        return mesh
