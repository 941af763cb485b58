"""The figures explain themselves: the episode GIF (real time, goal, verdict) and the prediction strip."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from cloth_gym.plotting import plot_mesh_frames, save_episode_gif
from cloth_gym.sim.mesh import grid_positions


def _episode(n_steps: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A flat 8×8 cloth hanging in X–Z that slides 0.05 m per step along +Y; goal at the end."""
    rest = grid_positions(8, 1.0) + np.array([0.0, 0.0, 1.5])
    meshes = np.stack([rest + np.array([0.0, 0.05 * t, 0.0]) for t in range(n_steps + 1)])
    return meshes.reshape(n_steps + 1, -1), meshes[-1]


def _frames(path) -> list[tuple[np.ndarray, int]]:
    image = Image.open(path)
    out = []
    for index in range(image.n_frames):
        image.seek(index)
        out.append((np.asarray(image.convert("RGB")), image.info["duration"]))
    return out


def test_episode_gif_plays_in_real_time_and_holds_the_verdict(tmp_path):
    meshes, goal = _episode()
    path = save_episode_gif(meshes, tmp_path / "ep.gif", dt=0.05, goal_mesh=goal, title="slide", success=True,
                            verdict_detail="distance < 0.03 m", hold_s=1.0)
    frames = _frames(path)
    assert len(frames) == len(meshes)  # one frame per state: reset + each step
    assert [d for _, d in frames[:-1]] == [50] * (len(meshes) - 1)  # 20 Hz control -> 50 ms frames
    assert frames[-1][1] == 50 + 1000
    last = frames[-1][0].astype(int)
    green = (last[..., 1] > 110) & (last[..., 0] < 90) & (last[..., 2] < 90)
    assert green.sum() > 50  # the goal (dashed) and the green verdict
    assert not np.array_equal(frames[0][0], frames[-1][0])  # the cloth and the time text move


def test_episode_gif_failure_verdict_is_red_and_absent_before_the_end(tmp_path):
    meshes, goal = _episode(3)
    frames = _frames(save_episode_gif(meshes, tmp_path / "ep.gif", dt=0.1, goal_mesh=goal, success=False))
    assert [d for _, d in frames[:-1]] == [100] * 3

    def red(frame):
        f = frame.astype(int)
        return int(((f[..., 0] > 180) & (f[..., 1] < 80) & (f[..., 2] < 80)).sum())

    assert red(frames[-1][0]) > red(frames[-2][0]) + 50  # "FAILURE" appears on the last frame only


def test_episode_gif_uses_the_given_distance_and_rejects_bad_input(tmp_path):
    meshes, goal = _episode(2)
    seen = []

    def distance(mesh, target):
        seen.append(mesh.shape)
        return 0.0

    save_episode_gif(meshes, tmp_path / "a.gif", goal_mesh=goal, distance_fn=distance)
    assert seen == [(64, 3)] * 3
    with pytest.raises(ValueError, match=r"path must end with \.gif"):
        save_episode_gif(meshes, tmp_path / "a.png")
    with pytest.raises(ValueError, match="dt"):
        save_episode_gif(meshes, tmp_path / "a.gif", dt=0.0)
    with pytest.raises(ValueError, match="goal_mesh must have the shape"):
        save_episode_gif(meshes, tmp_path / "a.gif", goal_mesh=np.zeros((16, 3)))
    with pytest.raises(ValueError, match="meshes"):
        save_episode_gif(np.full((3, 192), np.nan), tmp_path / "a.gif")
    with pytest.raises(TypeError, match="success"):
        save_episode_gif(meshes, tmp_path / "a.gif", success="yes")
    assert not (tmp_path / "a.png").exists()


def test_prediction_strip_has_a_legend_and_the_error(tmp_path):
    meshes, _ = _episode(4)
    import matplotlib.image

    plain = matplotlib.image.imread(plot_mesh_frames(meshes, [0, 2, 4], tmp_path / "true.png", title="t"))
    two = matplotlib.image.imread(plot_mesh_frames(meshes, [0, 2, 4], tmp_path / "pred.png",
                                                   predicted=meshes + 0.05, title="t"))
    assert two.shape[0] > 1.5 * plain.shape[0] - 100  # a second row (plus the shared legend)
    orange = (two[..., 0] > 0.9) & (two[..., 1] > 0.4) & (two[..., 1] < 0.6) & (two[..., 2] < 0.2)
    assert orange.sum() > 200  # predicted meshes, the error titles and the legend entry
