"""Property-based fuzzing of the cgpdm public entry points (Hypothesis).

Every call either works (finite results of the documented shapes) or raises ValueError/TypeError
whose message names the offending argument. The default run draws a few examples per entry point
(seconds); ``-m slow`` runs the long variant of each property.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cgpdm import CGPDM, PCALinear, load_model

FAST = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
LONG = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
D, E, D_LAT = 6, 1, 2
MODELS = (CGPDM, PCALinear)


def _sequences(n_seq: int = 3, n: int = 8, seed: int = 0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(2, D))
    Ys, Us = [], []
    for _ in range(n_seq):
        u = rng.normal(size=(n - 1, E))
        z = np.cumsum(np.vstack([np.zeros((1, 2)), 0.3 * np.hstack([u, rng.normal(size=(n - 1, 1))])]), axis=0)
        Ys.append(np.tanh(z @ A) + 0.01 * rng.normal(size=(n, D)))
        Us.append(u)
    return Ys, Us


YS, US = _sequences()
FITTED = {cls: cls(D_LAT, seed=0).fit(YS, US, **({"max_iter": 3, "progress": False} if cls is CGPDM else {}))
          for cls in MODELS}


def _check_named(exc: BaseException, names: list[str]) -> None:
    """The exception is a ValueError/TypeError whose message mentions one of ``names``."""
    assert isinstance(exc, (ValueError, TypeError)), f"{type(exc).__name__}: {exc}"
    assert any(name in str(exc) for name in names), f"{exc!r} names none of {names}"


def _finite(*arrays) -> bool:
    return all(a is None or bool(np.isfinite(np.asarray(a)).all()) for a in arrays)


# ---------------------------------------------------------------- value strategies

junk = st.one_of(st.none(), st.booleans(), st.text(max_size=4), st.floats(allow_nan=True, allow_infinity=True),
                 st.integers(-10**20, 10**20), st.just([1, 2]), st.just(1 + 2j))
small_int = st.integers(-3, 6)
maybe = lambda valid: st.one_of(valid, junk)  # noqa: E731


def _array(shape_st, elements=None):
    elements = st.floats(-1e3, 1e3, allow_nan=False) if elements is None else elements
    return shape_st.flatmap(lambda shape: st.builds(
        lambda flat: np.asarray(flat, dtype=np.float64).reshape(shape),
        st.lists(elements, min_size=int(np.prod(shape)), max_size=int(np.prod(shape)))))


def _perturb(array: np.ndarray, kind: str) -> object:
    """Turn a valid array into a (possibly) bad one."""
    if kind == "nan" and array.size:
        out = array.copy()
        out.flat[0] = math.nan
        return out
    if kind == "complex":
        return array + 1j
    if kind == "string":
        return array.astype(str)
    if kind == "list":
        return array.tolist()
    if kind == "tensor":
        return torch.as_tensor(array)
    if kind == "float32":
        return array.astype(np.float32)
    if kind == "huge":
        return array * 1e300
    return array


kinds = st.sampled_from(["ok", "ok", "ok", "nan", "complex", "string", "list", "tensor", "float32", "huge"])


# ---------------------------------------------------------------- constructors


def _constructor_property(cls, data) -> None:
    options = {"latent_dim": maybe(small_int), "seed": maybe(st.integers(0, 2**40)),
               "device": st.sampled_from(["cpu", torch.device("cpu"), "nonsense", 3, None]),
               "dtype": st.sampled_from([torch.float64, torch.float32, torch.int64, "float64", None])}
    if cls is CGPDM:
        options.update(structure=st.sampled_from(["advanced", "naive", "fancy", 3, None]),
                       balance=maybe(st.sampled_from(["auto", 1.0, 0.5, -1.0, 0.0])),
                       dynamics_noise_floor=maybe(st.sampled_from(["auto", None, 0.0, 0.3, -0.1])))
    kwargs = {k: data.draw(v, label=k) for k, v in options.items() if data.draw(st.booleans(), label=f"use {k}")}
    try:
        model = cls(**kwargs)
    except Exception as exc:  # noqa: BLE001 - the property is about which exceptions
        _check_named(exc, list(kwargs))
        return
    assert model.latent_dim >= 1


@pytest.mark.parametrize("cls", MODELS)
@FAST
@given(data=st.data())
def test_fuzz_constructors(cls, data) -> None:
    _constructor_property(cls, data)


@pytest.mark.slow
@pytest.mark.parametrize("cls", MODELS)
@LONG
@given(data=st.data())
def test_fuzz_constructors_long(cls, data) -> None:
    _constructor_property(cls, data)


# ---------------------------------------------------------------- fit


def _fit_property(cls, data) -> None:
    n_seq = data.draw(st.integers(1, 3), label="P")
    lengths = data.draw(st.lists(st.integers(1, 7), min_size=n_seq, max_size=n_seq), label="lengths")
    D_data = data.draw(st.sampled_from([D, D, 1, 0]), label="D")
    scale = 10.0 ** data.draw(st.sampled_from([0, 0, -12, 12, -150, 150]), label="log10 scale")
    Ys = [scale * YS[p % len(YS)][:n, :D_data] for p, n in enumerate(lengths)]
    Us = [US[p % len(US)][: max(n - 1, 0)] for p, n in enumerate(lengths)]
    y_kind, u_kind = data.draw(kinds, label="Ys kind"), data.draw(kinds, label="Us kind")
    Ys = [_perturb(y, y_kind) for y in Ys]
    Us = None if data.draw(st.booleans(), label="Us None") else [_perturb(u, u_kind) for u in Us]
    options = {"max_iter": maybe(st.integers(-1, 2)), "tol": maybe(st.floats(0, 1e-3)),
               "history_size": maybe(st.integers(-1, 20)), "validation_every": maybe(st.integers(0, 3)),
               "patience": maybe(st.integers(0, 3)), "progress": st.sampled_from([False, "no", 0]),
               "optimise_latents": maybe(st.sampled_from([True, False, "auto"])),
               "latent_warmup": maybe(st.integers(-1, 2)), "validation_metric": st.sampled_from(["auto", "rmse", "x"])}
    kwargs = {k: data.draw(v, label=k) for k, v in options.items() if data.draw(st.booleans(), label=f"use {k}")}
    kwargs.setdefault("max_iter", 2)
    kwargs.setdefault("progress", False)
    latent_dim = data.draw(st.integers(1, 4), label="latent_dim")
    try:
        model = cls(latent_dim).fit(Ys, Us, **kwargs)
    except Exception as exc:  # noqa: BLE001
        _check_named(exc, ["Ys", "Us", "latent_dim", *kwargs])
        return
    U = np.zeros((2, 3, model.control_dim))
    X, Y = model.rollout(U)
    assert X.shape == (2, 4, latent_dim) and Y.shape == (2, 4, model.observation_dim)
    assert _finite(X, Y, model.predict(U[0]))


@pytest.mark.parametrize("cls", MODELS)
@FAST
@given(data=st.data())
def test_fuzz_fit(cls, data) -> None:
    _fit_property(cls, data)


@pytest.mark.slow
@pytest.mark.parametrize("cls", MODELS)
@LONG
@given(data=st.data())
def test_fuzz_fit_long(cls, data) -> None:
    _fit_property(cls, data)


# ---------------------------------------------------------------- rollout, predict, encode, decode, dynamics


def _call_property(cls, data) -> None:
    model = FITTED[cls]
    B = data.draw(st.integers(0, 3), label="B")
    T = data.draw(st.integers(0, 4), label="T")
    E_call = data.draw(st.sampled_from([E, E, 0, 2]), label="E")
    U = _perturb(data.draw(_array(st.just((B, T, E_call)), st.floats(-5, 5)), label="U"), data.draw(kinds))
    entry = data.draw(st.sampled_from(["rollout", "predict", "encode", "decode", "dynamics"]), label="entry")
    kwargs: dict[str, object] = {}
    try:
        if entry == "rollout":
            if data.draw(st.booleans(), label="x0?"):
                kwargs["x0"] = _perturb(np.zeros(data.draw(st.sampled_from([(D_LAT,), (B, D_LAT), (B + 1, D_LAT), (3,)]))),
                                        data.draw(kinds))
            if data.draw(st.booleans(), label="samples?"):
                kwargs["n_samples"] = data.draw(maybe(st.integers(-1, 3)), label="n_samples")
                kwargs["seed"] = data.draw(maybe(st.integers(-1, 2**31)), label="seed")
            kwargs["return_Y"] = data.draw(st.sampled_from([True, False, "yes"]), label="return_Y")
            X, Y = model.rollout(U, **kwargs)
            lead = (B,) if kwargs.get("n_samples") is None else (B, kwargs["n_samples"])
            assert X.shape == (*lead, T + 1, D_LAT) and _finite(X, Y)
        elif entry == "predict":
            kwargs["return_var"] = data.draw(st.sampled_from([True, False, 1]), label="return_var")
            out = model.predict(U[0] if isinstance(U, np.ndarray) and B else U, **kwargs)
            assert _finite(*(out if isinstance(out, tuple) else (out,)))
        elif entry == "encode":
            D_call = data.draw(st.sampled_from([D, D, D - 1]), label="D")
            Y = _perturb(YS[0][:B, :D_call], data.draw(kinds))
            if data.draw(st.booleans(), label="prior?"):
                kwargs["x_prior"] = _perturb(np.zeros((data.draw(st.sampled_from([B, B + 1])), D_LAT)), data.draw(kinds))
                kwargs["prior_var"] = data.draw(st.one_of(st.none(), st.floats(-1, 1), st.just(np.ones(D_LAT)),
                                                          st.just(np.ones(3))), label="prior_var")
            kwargs["n_starts"] = data.draw(maybe(st.integers(-1, 3)), label="n_starts")
            kwargs["max_iter"] = data.draw(maybe(st.integers(-1, 5)), label="max_iter")
            out = model.encode(Y, **kwargs)
            assert out.shape == (B, D_LAT) and bool(torch.isfinite(out).all())
        elif entry == "decode":
            X = _perturb(np.zeros((B, data.draw(st.sampled_from([D_LAT, D_LAT, 1])))), data.draw(kinds))
            mean, var = model.decode(X)
            assert mean.shape == (B, D) and bool(torch.isfinite(mean).all() and (var >= 0).all())
        else:
            x = _perturb(np.zeros((B, D_LAT)), data.draw(kinds))
            u = _perturb(np.zeros((data.draw(st.sampled_from([B, B + 1])), E_call)), data.draw(kinds))
            mean, var = model.dynamics(x, u)
            assert mean.shape == (B, D_LAT) and bool(torch.isfinite(mean).all() and (var >= 0).all())
    except (AssertionError, KeyError):
        raise
    except Exception as exc:  # noqa: BLE001
        _check_named(exc, ["U", "x0", "Y", "X", "x", "u", *kwargs])


@pytest.mark.parametrize("cls", MODELS)
@FAST
@given(data=st.data())
def test_fuzz_prediction_calls(cls, data) -> None:
    _call_property(cls, data)


@pytest.mark.slow
@pytest.mark.parametrize("cls", MODELS)
@LONG
@given(data=st.data())
def test_fuzz_prediction_calls_long(cls, data) -> None:
    _call_property(cls, data)


# ---------------------------------------------------------------- model files


def _file_property(cls, data) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "m.cgpdm"
        FITTED[cls].save(path)
        how = data.draw(st.sampled_from(["bytes", "truncate", "tensor", "config"]), label="corruption")
        if how in ("bytes", "truncate"):
            raw = bytearray(path.read_bytes())
            if how == "truncate":
                raw = raw[: data.draw(st.integers(0, len(raw) - 1), label="keep")]
            else:
                for _ in range(data.draw(st.integers(1, 8), label="flips")):
                    raw[data.draw(st.integers(0, len(raw) - 1))] ^= data.draw(st.integers(1, 255))
            path.write_bytes(bytes(raw))
        else:
            body = torch.load(path, weights_only=True)
            if how == "tensor":
                key = data.draw(st.sampled_from(sorted(body["tensors"])), label="key")
                t = body["tensors"][key]
                edit = data.draw(st.sampled_from(["nan", "scale", "drop_row", "float32", "zero", "remove"]), label="edit")
                if edit == "remove":
                    del body["tensors"][key]
                elif edit == "drop_row" and t.ndim and t.shape[0] > 1:
                    body["tensors"][key] = t[:-1]
                elif edit == "float32" and t.is_floating_point():
                    body["tensors"][key] = t.float()
                elif t.is_floating_point() and t.numel():
                    flat = t.clone().reshape(-1)
                    flat[0] = {"nan": math.nan, "scale": float(flat[0]) * 1.5 + 1.0}.get(edit, 0.0)
                    body["tensors"][key] = flat.reshape(t.shape)
            else:
                key = data.draw(st.sampled_from(sorted(body["config"])), label="config key")
                body["config"][key] = data.draw(junk, label="value")
            torch.save(body, path)
        try:
            model = (cls.load if data.draw(st.booleans(), label="via load_model") else load_model)(path)
        except Exception as exc:  # noqa: BLE001
            _check_named(exc, [str(path), "model file"])
            return
        X, Y = model.rollout(np.zeros((1, 3, model.control_dim)))
        assert _finite(X, Y)


@pytest.mark.parametrize("cls", MODELS)
@FAST
@given(data=st.data())
def test_fuzz_model_files(cls, data) -> None:
    _file_property(cls, data)


@pytest.mark.slow
@pytest.mark.parametrize("cls", MODELS)
@LONG
@given(data=st.data())
def test_fuzz_model_files_long(cls, data) -> None:
    _file_property(cls, data)
