"""agents.ClothModel (frames, held corners, save/load, input checks) and agents.select_model.

Data: 8 short trajectories (30 steps) of the PyBullet cloth under the paper's oscillation law;
the CGPDMs are fitted for a few L-BFGS iterations only (what is tested is the wrapper's
exactness, not the model's accuracy).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents import ClothModel, ClothRollout, select_model
from agents.model.frames import FRAMES
from agents.model.selection import validation_error
from cgpdm import CGPDM

FIT = {"max_iter": 8, "progress": False}


@pytest.fixture(scope="module")
def cloth():
    from cloth_gym.data import collect_dataset

    ds = collect_dataset(60.0, 8, seed=3, n_steps=30, workers=1, progress=False)
    assert not ds.unstable.any()
    return list(ds.Y), list(ds.U)  # Y [31, 192], U [31, 2] (last row unused)


@pytest.fixture(scope="module")
def fitted(cloth):
    Ys, Us = cloth
    return {frame: ClothModel(CGPDM(3, seed=0), frame=frame).fit(Ys[:5], Us[:5], **FIT)
            for frame in FRAMES}


def _true_edge(Y: np.ndarray) -> np.ndarray:
    nodes = Y.reshape(*Y.shape[:-1], 64, 3)
    return (nodes[..., 56, :] + nodes[..., 63, :]) / 2


def test_frame_round_trip_is_exact(fitted, cloth):
    Y = np.stack(cloth[0][5:])  # [3, 31, 192]
    model = fitted["held_edge"]
    Y_frame = model.to_frame(Y)
    assert np.abs(Y_frame.reshape(3, 31, 64, 3)[:, :, [56, 63]].mean(2)).max() < 1e-15  # held edge at 0
    np.testing.assert_allclose(model.to_world(Y_frame, model.held_edge_of(Y)), Y, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(fitted["world"].to_frame(Y), Y)
    level = fitted["held_edge_xy"]
    edge = level.to_frame(Y).reshape(3, 31, 64, 3)[:, :, [56, 63]].mean(2)
    assert np.abs(edge[..., :2]).max() < 1e-15  # horizontally at the held edge ...
    np.testing.assert_allclose(edge[..., 2], _true_edge(Y)[..., 2], rtol=0, atol=1e-15)  # ... at world height
    np.testing.assert_allclose(level.to_world(level.to_frame(Y), level.held_edge_of(Y)), Y, rtol=0, atol=1e-15)


def test_geometry_from_training_meshes(fitted):
    for model in fitted.values():
        np.testing.assert_allclose(model.ee0, [0.0, 0.0, 1.5], atol=1e-12)
        assert model.side == pytest.approx(1.0, abs=1e-9)
        np.testing.assert_allclose(model.held_offsets, [[-0.5, 0, 0], [0.5, 0, 0]], atol=1e-9)
        assert model.ee0_spread < 1e-12


def test_held_edge_path_pads_and_accumulates(fitted):
    model = fitted["held_edge"]
    U = np.array([[0.1, 0.0], [0.0, -0.05], [0.02, 0.03]])
    path = model.held_edge_path(U, ee0=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(path, [[1, 2, 3], [1, 2.1, 3], [1, 2.1, 2.95], [1, 2.12, 2.98]], atol=1e-15)
    batch = model.held_edge_path(np.stack([U, -U]), ee0=np.zeros((2, 3)))
    assert batch.shape == (2, 4, 3)
    np.testing.assert_allclose(batch[1], -(path - [1, 2, 3]), atol=1e-15)


@pytest.mark.parametrize("frame", FRAMES)
def test_held_corners_exact_on_their_path(fitted, cloth, frame):
    model = fitted[frame]
    Ys, Us = cloth
    U = Us[6][:-1]
    Y_hat, var = model.predict(U, return_var=True)
    path = model.held_edge_path(U)
    nodes = Y_hat.reshape(-1, 64, 3)
    np.testing.assert_array_equal(nodes[:, 56], path + [-0.5, 0, 0])
    np.testing.assert_array_equal(nodes[:, 63], path + [0.5, 0, 0])
    np.testing.assert_allclose(path, _true_edge(Ys[6]), atol=1e-12)  # the sim's hands follow the controls
    assert np.all(var.reshape(-1, 64, 3)[:, [56, 63]] == 0) and np.all(var >= 0) and var.max() > 0
    roll = model.rollout(np.stack([u[:-1] for u in Us[5:8]]), n_samples=2, seed=1)
    corners = roll.Y.reshape(3, 2, 31, 64, 3)[..., [56, 63], :]
    np.testing.assert_array_equal(corners, roll.ee[..., None, :] + model.held_offsets)
    mean, dvar = model.decode(torch.as_tensor(roll.X[0, 0]), roll.ee[0, 0])
    np.testing.assert_array_equal(mean.numpy().reshape(31, 64, 3)[:, [56, 63]],
                                  roll.ee[0, 0][:, None] + model.held_offsets)
    assert torch.all(dvar.reshape(31, 64, 3)[:, [56, 63]] == 0)


def test_held_edge_model_equals_manual_transform_plus_cgpdm(fitted, cloth):
    Ys, Us = cloth
    ee = [_true_edge(Y) for Y in Ys[:5]]
    manual = [(Y.reshape(-1, 64, 3) - e[:, None]).reshape(-1, 192) for Y, e in zip(Ys[:5], ee)]
    inner = CGPDM(3, seed=0).fit(manual, Us[:5], **FIT)
    model = fitted["held_edge"]
    U = Us[7][:-1]
    path = np.concatenate([[[0.0, 0.0, 1.5]], [0.0, 0.0, 1.5] + np.cumsum(np.c_[np.zeros(30), U], axis=0)])
    expected = (inner.predict(U).reshape(-1, 64, 3) + path[:, None]).reshape(-1, 192)
    np.testing.assert_allclose(model.predict(U), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.x0, inner.x0, rtol=0, atol=1e-12)
    x = torch.as_tensor(inner.latent_trajectories[0][:4])
    u = torch.as_tensor(Us[0][:4])
    for a, b in zip(model.dynamics(x, u), inner.dynamics(x, u)):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_world_model_equals_bare_cgpdm_off_the_corners(fitted, cloth):
    Ys, Us = cloth
    inner = CGPDM(3, seed=0).fit(Ys[:5], Us[:5], **FIT)
    U = Us[6][:-1]
    free = np.setdiff1d(np.arange(64), [56, 63])
    got = fitted["world"].predict(U).reshape(-1, 64, 3)[:, free]
    np.testing.assert_allclose(got, inner.predict(U).reshape(-1, 64, 3)[:, free], rtol=0, atol=1e-12)


@pytest.mark.parametrize("frame", FRAMES)
def test_rollout_batched_equals_predict_per_sequence(fitted, cloth, frame):
    model = fitted[frame]
    Ys, Us = cloth
    U = np.stack([u[:-1] for u in Us[5:8]])
    ee0 = np.array([[0.0, 0.0, 1.5], [0.1, -0.2, 1.4], [0.0, 0.3, 1.6]])
    roll = model.rollout(U, ee0=ee0)
    assert isinstance(roll, ClothRollout)
    assert roll.X.shape == (3, 31, 3) and roll.Y.shape == (3, 31, 192) and roll.ee.shape == (3, 31, 3)
    for b in range(3):
        np.testing.assert_allclose(roll.Y[b], model.predict(U[b], ee0=ee0[b]), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(roll.ee[b], model.held_edge_path(U[b], ee0[b]))


@pytest.mark.parametrize("frame", FRAMES)
def test_encode_decode_through_the_frame(fitted, cloth, frame):
    model = fitted[frame]
    Y = cloth[0][0][::6]  # training meshes [6, 192]
    X = model.encode(Y)
    assert X.shape == (6, 3)
    mean, var = model.decode(X, model.held_edge_of(Y))
    assert mean.shape == var.shape == (6, 192)
    err = np.linalg.norm((mean.numpy() - Y).reshape(6, 64, 3), axis=2).mean()
    assert err < 0.1
    shifted = model.encode(Y + np.tile([0.0, 0.3, 0.0], 64), ee=model.held_edge_of(Y) + [0.0, 0.3, 0.0])
    if frame != "world":  # a rigid horizontal shift of cloth and hands is the same shape in these frames
        torch.testing.assert_close(shifted, X, rtol=0, atol=1e-6)  # same optimum, BFGS rounding


@pytest.mark.parametrize("frame", FRAMES)
def test_save_load_bit_identical(fitted, cloth, tmp_path, frame):
    model = fitted[frame]
    Ys, Us = cloth
    path = model.save(tmp_path / "cloth_model.pt")
    loaded = ClothModel.load(path)
    assert (loaded.frame, loaded.held_nodes, loaded.latent_dim, loaded.control_dim) == \
        (model.frame, model.held_nodes, model.latent_dim, model.control_dim)
    np.testing.assert_array_equal(loaded.ee0, model.ee0)
    np.testing.assert_array_equal(loaded.held_offsets, model.held_offsets)
    U = Us[6][:-1]
    for a, b in zip(model.predict(U, return_var=True), loaded.predict(U, return_var=True)):
        np.testing.assert_array_equal(a, b)
    U_b = np.stack([u[:-1] for u in Us[5:8]])
    for a, b in zip(model.rollout(U_b, n_samples=2, seed=4), loaded.rollout(U_b, n_samples=2, seed=4)):
        np.testing.assert_array_equal(a, b)
    torch.testing.assert_close(loaded.encode(Ys[6][:3]), model.encode(Ys[6][:3]), rtol=0, atol=0)


def test_load_rejects_foreign_and_corrupt_files(fitted, tmp_path):
    bare = tmp_path / "bare.pt"
    fitted["world"].model.save(bare)
    with pytest.raises(ValueError, match="not a ClothModel file"):
        ClothModel.load(bare)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    with pytest.raises(ValueError):
        ClothModel.load(junk)
    with pytest.raises(FileNotFoundError):
        ClothModel.load(tmp_path / "missing.pt")


def test_bad_inputs_raise_value_error_naming_them(fitted, cloth):
    Ys, Us = cloth
    new = lambda: ClothModel(CGPDM(2, seed=0))  # noqa: E731
    with pytest.raises(ValueError, match=r"Us\[1\].*E = 1"):
        new().fit(Ys[:2], [Us[0], Us[1][:, :1]], **FIT)
    with pytest.raises(ValueError, match=r"Us\[0\].*E = 4"):
        new().fit(Ys[:1], [np.c_[Us[0], Us[0]]], **FIT)
    with pytest.raises(ValueError, match=r"Ys\[0\].*D = 190"):
        new().fit([Ys[0][:, :190]], Us[:1], **FIT)
    with pytest.raises(ValueError, match=r"Ys\[0\].*out of range"):
        new().fit([Ys[0][:, :150]], Us[:1], **FIT)
    with pytest.raises(ValueError, match=r"Ys\[1\] has D = 195.*expected 192"):
        new().fit([Ys[0], np.c_[Ys[1], Ys[1][:, :3]]], Us[:2], **FIT)
    bad = Ys[1].copy()
    bad[3, 7] = np.nan
    with pytest.raises(ValueError, match=r"Ys\[1\].*NaN"):
        new().fit([Ys[0], bad], Us[:2], **FIT)
    with pytest.raises(ValueError, match=r"Us\[0\].*N_p"):
        new().fit(Ys[:1], [Us[0][:10]], **FIT)
    model = fitted["held_edge"]
    with pytest.raises(ValueError, match="ee0"):
        model.predict(Us[0][:-1], ee0=[0.0, 1.5])
    with pytest.raises(ValueError, match="ee0"):
        model.rollout(np.stack([Us[0][:-1]] * 2), ee0=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"U has E = 3"):
        model.predict(np.c_[np.zeros(30), Us[0][:-1]])
    with pytest.raises(ValueError, match="U contains NaN"):
        model.predict(np.full((5, 2), np.nan))
    with pytest.raises(ValueError, match="ee must"):
        model.decode(torch.zeros(2, 3), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="frame"):
        ClothModel(CGPDM(2), frame="hands")
    with pytest.raises(ValueError, match="held_nodes"):
        ClothModel(CGPDM(2), held_nodes=(56, 56))
    with pytest.raises(TypeError, match="CGPDM API"):
        ClothModel(object())
    with pytest.raises(RuntimeError, match="not fitted"):
        ClothModel(CGPDM(2)).predict(Us[0][:-1])


def test_three_component_controls_and_ee0_spread(cloth):
    Ys, Us = cloth
    shifted = Ys[1] + np.tile([0.004, 0.0, 0.0], 64)  # a 4 mm offset start, moved along +X by ΔX
    Us3 = [np.c_[np.zeros(31), Us[0]], np.c_[np.zeros(31), Us[1]]]
    model = ClothModel(CGPDM(2, seed=0)).fit([Ys[0], shifted], Us3, **FIT)  # each start is its own
    np.testing.assert_allclose(model.train_starts, [[0.0, 0.0, 1.5], [0.004, 0.0, 1.5]], atol=1e-12)
    np.testing.assert_allclose(model.ee0, [0.002, 0.0, 1.5], atol=1e-12)
    assert model.control_dim == 3 and model.ee0_spread == pytest.approx(0.002)
    U = np.c_[np.full(30, 0.01), Us[2][:-1]]
    with pytest.warns(UserWarning, match="different held-edge positions"):  # relying on the mean start
        path = model.held_edge_path(U)
    np.testing.assert_allclose(path[-1] - path[0], U.sum(0), atol=1e-14)


def test_select_model_picks_the_lowest_validation_error(cloth):
    Ys, Us = cloth
    result = select_model(Ys[:4], Us[:4], Ys[4:6], Us[4:6], latent_dims=(1, 3, 500), structures=("advanced",),
                          frames=("held_edge", "world"), fit_options={"max_iter": 6}, progress=False,
                          keep_models=True)
    assert len(result.rows) == 6
    failed = [r for r in result.rows if r.candidate.latent_dim == 500]
    assert all(r.val_error == np.inf and r.status.startswith("fit failed") for r in failed)
    ok = [(r, m) for r, m in zip(result.rows, result.models) if m is not None]
    for row, model in ok:  # the table holds each candidate's own validation error
        assert validation_error(model, Ys[4:6], Us[4:6]) == pytest.approx(row.val_error, rel=1e-12)
    best_row = min((r for r, _ in ok), key=lambda r: r.val_error)
    assert result.best_row is best_row
    assert (result.best.frame, result.best.latent_dim) == (best_row.candidate.frame, best_row.candidate.latent_dim)
    assert validation_error(result.best, Ys[4:6], Us[4:6]) == best_row.val_error
    assert "(selected)" in result.to_markdown() and result.to_csv().count("\n") == 7


def test_select_model_rejects_bad_axes_and_data(cloth):
    Ys, Us = cloth
    with pytest.raises(ValueError, match="frames"):
        select_model(Ys[:2], Us[:2], Ys[2:3], Us[2:3], frames=("hands",), progress=False)
    with pytest.raises(ValueError, match="latent_dims"):
        select_model(Ys[:2], Us[:2], Ys[2:3], Us[2:3], latent_dims=(), progress=False)
    with pytest.raises(ValueError, match=r"val_Us\[0\]"):
        select_model(Ys[:2], Us[:2], Ys[2:3], [Us[2][:, :1]], progress=False)


def test_pca_linear_inner_model_round_trip(cloth, tmp_path):
    baselines = pytest.importorskip("cgpdm.baselines")
    Ys, Us = cloth
    model = ClothModel(baselines.PCALinear(latent_dim=4)).fit(Ys[:5], Us[:5])
    U = Us[6][:-1]
    Y_hat = model.predict(U)
    np.testing.assert_array_equal(Y_hat.reshape(-1, 64, 3)[:, 63], model.held_edge_path(U) + [0.5, 0, 0])
    loaded = ClothModel.load(model.save(tmp_path / "pca.pt"))
    assert type(loaded.model).__name__ == "PCALinear"
    np.testing.assert_array_equal(loaded.predict(U), Y_hat)
