"""Square cloth grid: documented node order, triangulation, OBJ export, PyBullet node mapping.

Node order (the authors' data release): node k sits in row ``k // n_side`` counted from the
free (bottom) edge and column ``k % n_side`` along +X. The cloth lies in the X–Z plane, Z up;
the held (top) row is the last one, so for 8×8 the held corners are nodes 56 and 63.
"""

from __future__ import annotations

import numpy as np

from cloth_gym.utils import atomic_open


def grid_positions(n_side: int, side_length: float) -> np.ndarray:
    """Flat cloth [n_side**2, 3] in meters, in documented node order.

    Frame: the midpoint of the top edge is the origin, the top edge spans
    X ∈ [−L/2, L/2], the cloth hangs along −Z down to Z = −L, Y = 0.
    """
    spacing = side_length / (n_side - 1)
    rows, cols = np.divmod(np.arange(n_side * n_side), n_side)
    x = -side_length / 2 + cols * spacing
    z = -side_length + rows * spacing
    return np.stack([x, np.zeros_like(x), z], axis=1).astype(np.float64)


def grid_triangles(n_side: int) -> np.ndarray:
    """Triangles [2 (n_side−1)², 3] (node indices) with alternating diagonals.

    Alternating the diagonal from quad to quad gives shear links without a preferred
    direction, so the cloth does not twist one way under symmetric loads.
    """
    triangles = []
    for row in range(n_side - 1):
        for col in range(n_side - 1):
            a = row * n_side + col
            b, d = a + 1, a + n_side
            e = d + 1
            if (row + col) % 2 == 0:
                triangles += [(a, b, e), (a, e, d)]
            else:
                triangles += [(a, b, d), (b, e, d)]
    return np.asarray(triangles, dtype=np.int64)


def structural_edges(n_side: int) -> np.ndarray:
    """Horizontal and vertical grid edges [2 n_side (n_side−1), 2] (node index pairs).

    Their rest length is ``side_length / (n_side − 1)``; used to measure stretch.
    """
    index = np.arange(n_side * n_side).reshape(n_side, n_side)
    horizontal = np.stack([index[:, :-1].ravel(), index[:, 1:].ravel()], axis=1)
    vertical = np.stack([index[:-1, :].ravel(), index[1:, :].ravel()], axis=1)
    return np.concatenate([horizontal, vertical], axis=0)


def edge_strain(mesh: np.ndarray, n_side: int, side_length: float) -> np.ndarray:
    """Relative stretch (length / rest − 1) of every structural edge, [..., n_edges].

    ``mesh`` is [..., n_side**2, 3] in meters; leading axes (e.g. time) are kept.
    """
    edges = structural_edges(n_side)
    lengths = np.linalg.norm(mesh[..., edges[:, 0], :] - mesh[..., edges[:, 1], :], axis=-1)
    return lengths / (side_length / (n_side - 1)) - 1.0


def held_nodes(n_side: int) -> tuple[int, int]:
    """The two held corners: the ends of the top row, (n(n−1), n²−1)."""
    return n_side * (n_side - 1), n_side * n_side - 1


def write_obj(path: str, vertices: np.ndarray, triangles: np.ndarray) -> None:
    """Write a Wavefront OBJ (``v`` lines in the given vertex order), atomically."""
    lines = [f"v {x:.12f} {y:.12f} {z:.12f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    with atomic_open(path, "w") as handle:
        handle.write("\n".join(lines) + "\n")


def match_nodes(simulated: np.ndarray, expected: np.ndarray, tolerance: float) -> np.ndarray:
    """Permutation ``perm`` with ``simulated[perm[k]] ≈ expected[k]`` for every documented node k.

    Matches by position (nearest neighbour), so the node order never relies on how the
    physics engine numbers its nodes. Raises RuntimeError if the match is not a bijection
    within ``tolerance`` meters.
    """
    if simulated.shape != expected.shape:
        raise RuntimeError(f"simulated mesh has shape {simulated.shape}, expected {expected.shape}")
    distances = np.linalg.norm(expected[:, None, :] - simulated[None, :, :], axis=2)
    perm = np.argmin(distances, axis=1)
    worst = distances[np.arange(len(perm)), perm].max()
    if worst > tolerance or len(np.unique(perm)) != len(perm):
        raise RuntimeError(
            f"cannot map simulation nodes to the grid (worst mismatch {worst:.3g} m, "
            f"{len(np.unique(perm))} distinct of {len(perm)})"
        )
    return perm
