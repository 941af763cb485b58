"""Hardening of the cgpdm entry points (issue 10): model files are checked, degenerate sizes work
or are refused by name, extreme scales work or say what is wrong, and wrong types name the argument."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from cgpdm import CGPDM, PCALinear, load_model
from tests.synthetic import pendulum_sequences

MODELS = (CGPDM, PCALinear)
FIT = {CGPDM: {"max_iter": 8, "progress": False}, PCALinear: {}}


@pytest.fixture(scope="module")
def data():
    Ys, Us, _ = pendulum_sequences(3, 20, seed=0)
    return Ys, Us


@pytest.fixture(scope="module")
def fitted(data):
    return {cls: cls(2, seed=0).fit(*data, **FIT[cls]) for cls in MODELS}


@pytest.fixture(scope="module")
def cgpdm_file(fitted, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("files") / "model.cgpdm"
    fitted[CGPDM].save(path)
    return path


def _tampered(path: Path, tmp_path: Path, edit) -> Path:
    body = torch.load(path, weights_only=True)
    edit(body)
    out = tmp_path / "tampered.cgpdm"
    torch.save(body, out)
    return out


# ---------------------------------------------------------------- model files


@pytest.mark.parametrize(("edit", "match"), [
    (lambda b: b["tensors"]["param.log_w_y"].fill_(float("nan")), "parameter 'log_w_y' contains NaN"),
    (lambda b: b["tensors"]["param.X"].__setitem__((0, 0), float("inf")), "parameter 'X' contains NaN"),
    (lambda b: b["tensors"]["cache.alpha_y"].__setitem__((1, 1), float("nan")), "'alpha_y' contains NaN"),
    (lambda b: b["tensors"]["cache.alpha_x"].mul_(1.001), "'alpha_x' does not match the stored parameters"),
    (lambda b: b["tensors"]["cache.L_y"].__setitem__((3, 2), 0.5), "'L_y' does not match"),
    (lambda b: b["tensors"]["param.X"].add_(1e-3), "does not match the stored parameters"),
    (lambda b: b["tensors"]["data.Y"].mul_(1.01), "does not match the stored parameters"),
    (lambda b: b["tensors"].__setitem__("data.lengths", torch.tensor([21, 21, 20])), "sequence lengths"),
    (lambda b: b["tensors"].__setitem__("data.lengths", torch.tensor([62, 1])), "sequence lengths"),
    (lambda b: b["tensors"].__setitem__("data.lengths", torch.tensor([21.0, 21.0, 21.0])), "lengths"),
    (lambda b: b["tensors"].__setitem__("data.U", b["tensors"]["data.U"][:-1]), "sequence lengths"),
    (lambda b: b["tensors"].__setitem__("data.Y", b["tensors"]["data.Y"].float()), "dtype"),
    (lambda b: b["tensors"].__setitem__("cache.L_x", b["tensors"]["cache.L_x"][:-1]), "'L_x' has shape"),
    (lambda b: b["config"].__setitem__("latent_dim", 3), "inconsistent"),
    (lambda b: b["config"].__setitem__("structure", "fancy"), "structure"),
    (lambda b: b["config"].__setitem__("dtype", "float16"), "inconsistent"),
    (lambda b: b["config"].__setitem__("seed", -4), "seed"),
    (lambda b: b["tensors"].pop("cache.L_y"), "cache.L_y"),
    (lambda b: b.__setitem__("config", ["not", "a", "dict"]), "None"),
])
def test_cgpdm_load_rejects_inconsistent_files(cgpdm_file: Path, tmp_path: Path, edit, match) -> None:
    bad = _tampered(cgpdm_file, tmp_path, edit)
    with pytest.raises(ValueError, match=match):
        CGPDM.load(bad)


def test_untampered_file_still_loads_bit_identically(cgpdm_file: Path, fitted) -> None:
    loaded = CGPDM.load(cgpdm_file)
    U = np.zeros((2, 6, 1))
    assert all(np.array_equal(a, b) for a, b in zip(loaded.rollout(U), fitted[CGPDM].rollout(U)))


@pytest.mark.parametrize("cls", MODELS)
def test_load_reports_a_bad_device_argument_as_such(cls, fitted, tmp_path: Path) -> None:
    path = tmp_path / "m.cgpdm"
    fitted[cls].save(path)
    for device, error in (("nonsense", ValueError), (3.5, TypeError), (None, TypeError)):
        with pytest.raises(error, match="device") as info:
            cls.load(path, device=device)
        assert "inconsistent" not in str(info.value) and "corrupt" not in str(info.value)
        with pytest.raises(error, match="device"):
            load_model(path, device=device)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device 'cuda' is not available"):
            cls.load(path, device="cuda")


def test_pcalinear_load_rejects_nan_and_inconsistent_data(fitted, tmp_path: Path) -> None:
    path = tmp_path / "p.cgpdm"
    fitted[PCALinear].save(path)
    for edit, match in (
        (lambda b: b["tensors"]["param.dynamics_var"].fill_(float("nan")), "'dynamics_var' contains NaN"),
        (lambda b: b["tensors"]["data.Y"].mul_(2.0), "does not match a refit"),
        (lambda b: b["tensors"].__setitem__("data.lengths", torch.tensor([30, 30])), "sequence lengths"),
    ):
        with pytest.raises(ValueError, match=match):
            PCALinear.load(_tampered(path, tmp_path, edit))


# ---------------------------------------------------------------- degenerate sizes


@pytest.mark.parametrize("cls", MODELS)
def test_empty_batches_and_zero_horizons(cls, fitted) -> None:
    m = fitted[cls]
    X, Y = m.rollout(np.zeros((0, 5, 1)))
    assert X.shape == (0, 6, 2) and Y.shape == (0, 6, 60)
    X, Y = m.rollout(np.zeros((0, 5, 1)), n_samples=3, seed=0)
    assert X.shape == (0, 3, 6, 2) and Y.shape == (0, 3, 6, 60)
    X, Y = m.rollout(np.zeros((2, 0, 1)))
    assert X.shape == (2, 1, 2) and np.array_equal(X[:, 0], np.broadcast_to(m.x0, (2, 2)))
    np.testing.assert_allclose(Y[:, 0], m.decode(torch.as_tensor(X[:, 0]))[0].numpy(), atol=1e-12)
    assert m.predict(np.zeros((0, 1))).shape == (1, 60)
    assert m.encode(np.zeros((0, 60))).shape == (0, 2)
    assert [t.shape for t in m.decode(np.zeros((0, 2)))] == [(0, 60), (0, 60)]
    assert [t.shape for t in m.dynamics(np.zeros((0, 2)), np.zeros((0, 1)))] == [(0, 2), (0, 2)]


@pytest.mark.parametrize("cls", MODELS)
def test_latent_dim_beyond_the_training_rows_is_refused(cls, data) -> None:
    Ys, Us = data
    with pytest.raises(ValueError, match="latent_dim = 7 exceeds the number of training rows N = 6"):
        cls(7).fit([Ys[0][:3], Ys[1][:3]], [Us[0][:2], Us[1][:2]], **FIT[cls])


@pytest.mark.parametrize("cls", MODELS)
@pytest.mark.parametrize(("option", "value", "error"), [
    ("history_size", 0, ValueError), ("history_size", -3, ValueError), ("history_size", 2.0, ValueError),
    ("max_iter", -1, ValueError), ("max_iter", 1.5, ValueError), ("max_iter", True, ValueError),
    ("tol", float("nan"), ValueError), ("tol", -1e-3, ValueError), ("tol", "0", ValueError),
    ("validation_every", 0, ValueError), ("validation_every", "5", ValueError),
    ("patience", 0, ValueError), ("patience", "3", ValueError),
    ("validation_metric", "mae", ValueError), ("progress", "yes", TypeError), ("callback", 3, TypeError),
    ("latent_warmup", -1, ValueError), ("optimise_latents", "yes", TypeError),
])
def test_fit_options_are_named(cls, data, option, value, error) -> None:
    with pytest.raises(error, match=option):
        cls(2).fit(*data, **{**FIT[cls], option: value})


@pytest.mark.parametrize("cls", MODELS)
@pytest.mark.parametrize(("call", "error", "name"), [
    (lambda m: m.encode(np.zeros((1, 60)), n_starts=0), ValueError, "n_starts"),
    (lambda m: m.encode(np.zeros((1, 60)), n_starts=-2), ValueError, "n_starts"),
    (lambda m: m.encode(np.zeros((1, 60)), max_iter=-1), ValueError, "max_iter"),
    (lambda m: m.encode(np.zeros((1, 60)), use_variance="no"), TypeError, "use_variance"),
    (lambda m: m.rollout(np.zeros((1, 3, 1)), n_samples=2, seed=-1), ValueError, "seed"),
    (lambda m: m.rollout(np.zeros((1, 3, 1)), n_samples=2, seed="7"), ValueError, "seed"),
    (lambda m: m.rollout(np.zeros((1, 3, 1)), n_samples=2.0), ValueError, "n_samples"),
    (lambda m: m.rollout(np.zeros((1, 3, 1)), return_Y="no"), TypeError, "return_Y"),
    (lambda m: m.predict(np.zeros((3, 1)), return_var=1), TypeError, "return_var"),
    (lambda m: m.predict(np.zeros((3, 1)) + 1j), TypeError, "U must be real-valued"),
    (lambda m: m.rollout(np.zeros((1, 3, 1)), x0=np.zeros(2) + 0.5j), TypeError, "x0 must be real-valued"),
    (lambda m: m.encode(np.zeros((1, 60), dtype=complex)), TypeError, "Y must be real-valued"),
    (lambda m: m.dynamics(torch.zeros(1, 2, dtype=torch.complex128), torch.zeros(1, 1)), TypeError, "x must be"),
    (lambda m: m.predict([["a"], ["b"]]), TypeError, "U must be a numeric array"),
    (lambda m: m.predict(np.full((3, 1), 1e200)), ValueError, "U: the values reach magnitude 1e\\+200"),
])
def test_call_arguments_are_named(cls, fitted, call, error, name) -> None:
    with pytest.raises(error, match=name):
        call(fitted[cls])


@pytest.mark.parametrize("cls", MODELS)
@pytest.mark.parametrize(("kwargs", "error", "name"), [
    ({"seed": float("nan")}, ValueError, "seed"), ({"seed": "abc"}, ValueError, "seed"),
    ({"seed": -1}, ValueError, "seed"), ({"seed": 2**70}, ValueError, "seed"),
    ({"device": "nonsense"}, ValueError, "device"), ({"device": 3.5}, TypeError, "device"),
    ({"dtype": "float64"}, ValueError, "dtype"), ({"latent_dim": 2.0}, ValueError, "latent_dim"),
])
def test_constructor_arguments_are_named(cls, kwargs, error, name) -> None:
    with pytest.raises(error, match=name):
        cls(**kwargs)


def test_cgpdm_numeric_options_refuse_bools_and_accept_numpy_scalars() -> None:
    with pytest.raises(ValueError, match="balance"):
        CGPDM(balance=True)
    assert CGPDM(balance=np.float32(2.0)).balance == 2.0
    assert CGPDM(dynamics_noise_floor=np.float32(0.5)).dynamics_noise_floor == 0.5
    with pytest.raises(ValueError, match="structure"):
        CGPDM(structure=["advanced"])


@pytest.mark.parametrize("cls", MODELS)
def test_training_data_types_are_named(cls, data) -> None:
    Ys, Us = data
    with pytest.raises(TypeError, match=r"Ys\[1\] must be real-valued"):
        cls(2).fit([Ys[0], Ys[1] + 0j], Us[:2], **FIT[cls])
    with pytest.raises(TypeError, match=r"Us\[0\] must be real-valued"):
        cls(2).fit(Ys, [Us[0] * 1j, *Us[1:]], **FIT[cls])
    with pytest.raises(TypeError, match=r"Ys\[0\] must be a numeric array"):
        cls(2).fit([np.array([["a", "b"], ["c", "d"]])], None, **FIT[cls])
    with pytest.raises(ValueError, match="Us must be None or a list"):
        cls(2).fit(Ys, 5, **FIT[cls])


# ---------------------------------------------------------------- extreme scales


@pytest.mark.parametrize("cls", MODELS)
@pytest.mark.parametrize("scale", [1e-12, 1e12, 1e-100, 1e100])
def test_extreme_data_scales_are_fit_equivariantly(cls, data, fitted, scale) -> None:
    """Rescaling the observations rescales the predictions (a change of units changes nothing)."""
    Ys, Us = data
    m = cls(2, seed=0).fit([y * scale for y in Ys], Us, **FIT[cls])
    reference = fitted[cls].predict(Us[0])
    np.testing.assert_allclose(m.predict(Us[0]) / scale, reference, rtol=0, atol=1e-9 * np.abs(reference).max())


@pytest.mark.parametrize("cls", MODELS)
@pytest.mark.parametrize("scale", [1e-200, 1e200])
def test_unrepresentable_scales_are_named_not_called_constant(cls, data, scale) -> None:
    Ys, Us = data
    with pytest.raises(ValueError, match=r"Ys(\[0\])?: the (variation of the observations|values) .* rescale") \
            as info:
        cls(2).fit([y * scale for y in Ys], Us, **FIT[cls])
    assert "constant" not in str(info.value)
    with pytest.raises(ValueError, match=r"Us\[0\]: the values reach magnitude"):
        cls(2).fit(Ys, [u * 1e200 for u in Us], **FIT[cls])


@pytest.mark.parametrize("cls", MODELS)
def test_truly_constant_data_is_called_constant(cls, data) -> None:
    Ys, Us = data
    with pytest.raises(ValueError, match="constant"):
        cls(2).fit([np.full_like(y, 3.0) for y in Ys], Us, **FIT[cls])


@pytest.mark.parametrize("tag", [["CGPDM"], 3, None])
def test_load_model_names_the_file_for_a_corrupt_class_tag(cgpdm_file, tmp_path, tag):
    """A model file whose class tag is not a string is refused as a model file, never a TypeError."""
    path = _tampered(cgpdm_file, tmp_path, lambda body: body["config"].__setitem__("model_class", tag))
    with pytest.raises(ValueError, match="tampered.cgpdm"):
        load_model(path)
