"""SparseCGPDM: the Titsias bound of both GPs against the exact CGPDM objective, its predictive,
gradients, persistence and argument checks (small synthetic data, seconds)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.func import functional_call

from cgpdm import CGPDM, LatentDynamicsModel, SparseCGPDM, load_model
from cgpdm.serialization import read_payload, write_payload
from cgpdm.variational import select_inducing
from tests.synthetic import TanhEmbedding, pendulum_sequences

LATENT = 2
#: relative tolerance of the bound against the exact objective with all rows inducing
OBJECTIVE_RTOL = 1e-8


def _data(n_sequences: int = 3, n_steps: int = 14, dim: int = 8, seed: int = 0):
    Ys, Us, _ = pendulum_sequences(n_sequences, n_steps, seed, embedding=TanhEmbedding(dim, seed=1), noise_std=0.02)
    return Ys, Us


@pytest.fixture(scope="module")
def data():
    return _data()


def _exact(data, structure: str, max_iter: int) -> CGPDM:
    Ys, Us = data
    return CGPDM(latent_dim=LATENT, structure=structure).fit(Ys, Us, max_iter=max_iter, progress=False)


def _sparse_at(exact: CGPDM, data, inducing: int, index: tuple[torch.Tensor, torch.Tensor] | None = None,
               learn_inducing: bool = False) -> SparseCGPDM:
    """A SparseCGPDM on the same data at the exact model's parameters (inducing rows ``index``)."""
    Ys, Us = data
    sparse = SparseCGPDM(latent_dim=LATENT, structure=exact.structure, inducing=inducing,
                         learn_inducing=learn_inducing).fit(Ys, Us, max_iter=0)
    with torch.no_grad():
        for name, value in exact.state_dict().items():
            sparse.get_parameter(name).copy_(value)
    if index is not None:
        sparse._set_inducing(*index)
    sparse._refresh_cache()
    return sparse


def _terms(model: CGPDM) -> np.ndarray:
    with torch.no_grad():
        return np.array([float(v) for v in model.loss_terms()])


@pytest.mark.parametrize("structure,max_iter", [("advanced", 0), ("advanced", 5), ("naive", 0)])
def test_all_rows_inducing_is_the_exact_objective_and_predictive(data, structure: str, max_iter: int) -> None:
    exact = _exact(data, structure, max_iter)
    sparse = _sparse_at(exact, data, inducing=10_000)  # ≥ N: every training input is inducing
    N = sum(len(y) for y in data[0])
    assert sparse.n_inducing == (N, N - len(data[0]))
    np.testing.assert_allclose(_terms(sparse), _terms(exact), rtol=OBJECTIVE_RTOL, atol=0)
    rng = np.random.default_rng(3)
    x = np.concatenate([exact.latent_trajectories[0][:4], rng.normal(size=(4, LATENT))])
    u = rng.normal(size=(8, 1))
    for name in ("dynamics", "decode"):
        args = (x, u) if name == "dynamics" else (x,)
        (m_e, v_e), (m_s, v_s) = getattr(exact, name)(*args), getattr(sparse, name)(*args)
        np.testing.assert_allclose(m_s.numpy(), m_e.numpy(), rtol=0, atol=1e-8 * float(m_e.abs().max()))
        np.testing.assert_allclose(v_s.numpy(), v_e.numpy(), rtol=1e-6, atol=1e-12 * float(v_e.max()))
    U = np.stack([u_p[:8] for u_p in data[1]])
    np.testing.assert_allclose(sparse.rollout(U)[1], exact.rollout(U)[1], rtol=0, atol=1e-6)


@pytest.mark.parametrize("structure", ["advanced", "naive"])
def test_the_bound_objective_is_above_the_exact_one_for_random_inducing_subsets(data, structure: str) -> None:
    exact = _exact(data, structure, max_iter=5)
    L_exact = _terms(exact)
    N = exact.data.Y.shape[0]
    n_steps = exact.data.in_idx.numel()
    generator = torch.Generator().manual_seed(0)
    gaps = []
    for M in (2, 5, 12, 25):
        for _ in range(3):
            index = (torch.randperm(N, generator=generator)[:M].sort().values,
                     torch.randperm(n_steps, generator=generator)[:M].sort().values)
            L_sparse = _terms(_sparse_at(exact, data, inducing=M, index=index))
            assert np.all(L_sparse >= L_exact - 1e-9 * np.abs(L_exact)), (M, L_sparse, L_exact)
            gaps.append(L_sparse - L_exact)
    assert np.max(gaps) > 0  # the bound is not trivially tight


@pytest.mark.parametrize("structure,learn_inducing", [("advanced", False), ("advanced", True), ("naive", False)])
def test_gradcheck_of_the_bound(structure: str, learn_inducing: bool) -> None:
    Ys, Us = _data(n_sequences=2, n_steps=5, dim=4, seed=2)
    model = SparseCGPDM(latent_dim=LATENT, structure=structure, inducing=4,
                        learn_inducing=learn_inducing).fit(Ys, Us, max_iter=0)
    names = [name for name, _ in model.named_parameters()]
    values = tuple(p.detach().clone().requires_grad_(True) for _, p in model.named_parameters())

    def objective(*params: torch.Tensor) -> torch.Tensor:
        return functional_call(model, dict(zip(names, params)), ())

    assert torch.autograd.gradcheck(objective, values, eps=1e-6, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("learn_inducing", [False, True])
def test_save_load_round_trip_predicts_identically(data, tmp_path: Path, learn_inducing: bool) -> None:
    Ys, Us = data
    model = SparseCGPDM(latent_dim=LATENT, inducing=12, learn_inducing=learn_inducing, seed=4)
    model.fit(Ys, Us, max_iter=6, progress=False)
    assert isinstance(model, LatentDynamicsModel)
    assert model.loss_history[-1] < model.loss_history[0]
    path = tmp_path / "sparse.cgpdm"
    model.save(path)
    for loaded in (load_model(path), SparseCGPDM.load(path)):
        assert isinstance(loaded, SparseCGPDM)
        assert (loaded.inducing, loaded.learn_inducing, loaded.n_inducing) == (12, learn_inducing, (12, 12))
        assert loaded.loss_history == model.loss_history
        for a, b in zip(loaded.inducing_inputs(), model.inducing_inputs()):
            assert torch.equal(a, b)
        rng = np.random.default_rng(0)
        x, u = rng.normal(size=(5, LATENT)), rng.normal(size=(5, 1))
        for a, b in zip(loaded.dynamics(x, u) + loaded.decode(x), model.dynamics(x, u) + model.decode(x)):
            assert torch.equal(a, b)
        U = np.stack([u_p[:8] for u_p in Us])
        assert np.array_equal(loaded.predict(Us[0]), model.predict(Us[0]))
        for a, b in zip(loaded.rollout(U, n_samples=2, seed=1), model.rollout(U, n_samples=2, seed=1)):
            assert np.array_equal(a, b)
        assert torch.equal(loaded.encode(Ys[1][:4]), model.encode(Ys[1][:4]))


def test_a_tampered_file_is_rejected(data, tmp_path: Path) -> None:
    Ys, Us = data
    path = tmp_path / "sparse.cgpdm"
    SparseCGPDM(latent_dim=LATENT, inducing=6).fit(Ys, Us, max_iter=2, progress=False).save(path)
    body = read_payload(path)
    body["tensors"]["param.inducing_index_y"] = body["tensors"]["param.inducing_index_y"] + 1000
    write_payload(tmp_path / "bad_index.cgpdm", body)
    with pytest.raises(ValueError, match="inducing_index_y"):
        load_model(tmp_path / "bad_index.cgpdm")
    body = read_payload(path)
    body["tensors"]["cache.alpha_y"] = body["tensors"]["cache.alpha_y"] * 1.01
    write_payload(tmp_path / "bad_cache.cgpdm", body)
    with pytest.raises(ValueError, match="alpha_y"):
        load_model(tmp_path / "bad_cache.cgpdm")


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "200", None, np.float64(10.0)])
def test_bad_inducing_values_raise_a_clear_value_error(bad: object) -> None:
    with pytest.raises(ValueError, match="inducing"):
        SparseCGPDM(inducing=bad)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="learn_inducing"):
        SparseCGPDM(learn_inducing="yes")  # type: ignore[arg-type]


def test_inducing_selection_is_seeded_distinct_and_covers_the_inputs() -> None:
    inputs = torch.from_numpy(np.random.default_rng(0).normal(size=(300, 3)))
    index = select_inducing(inputs, 40, seed=7)
    assert index.dtype == torch.long and index.numel() == 40
    assert torch.equal(index, index.unique())  # sorted, distinct
    assert torch.equal(index, select_inducing(inputs, 40, seed=7))
    assert not torch.equal(index, select_inducing(inputs, 40, seed=8))
    assert torch.equal(select_inducing(inputs, 500, seed=0), torch.arange(300))
    duplicated = torch.cat([inputs[:5]] * 4)  # 5 distinct rows: at most 5 inducing
    assert select_inducing(duplicated, 10, seed=0).numel() == 5
    with pytest.raises(RuntimeError, match="sparse_posterior"):
        _ = SparseCGPDM().posterior
