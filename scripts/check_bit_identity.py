"""Bit-identity check of the cgpdm models across a refactoring.

On fixed seeds and small synthetic data (a seeded random linear-tanh system, generated here with
numpy only), fit :class:`cgpdm.CGPDM` (naive and advanced, with and without ``optimise_latents``,
one with a validation set, one with a dynamics noise floor and a latent warm-up) and
:class:`cgpdm.PCALinear`, and record fitted loss histories, parameters, hyperparameters,
``dynamics``/``decode`` means and variances, mean and sampled rollouts, ``predict``, ``encode``
(with and without a prior) and a ``save`` -> ``load`` round trip (the stored file's tensors and
the reloaded model's predictions) as arrays in one ``.npz``.

    python scripts/check_bit_identity.py --record outputs/bit_identity_baseline.npz
    python scripts/check_bit_identity.py --compare outputs/bit_identity_baseline.npz

``--compare`` recomputes everything and checks each array against the stored one with
``np.array_equal`` (shape, dtype and every bit of every value); it prints one table row per
model case and exits with status 1 if anything differs or is missing.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from cgpdm import CGPDM, LatentDynamicsModel, PCALinear, load_model
from cgpdm.serialization import read_payload
from cloth_gym import cli

Arrays = dict[str, np.ndarray]


def synthetic_data(seed: int, n_sequences: int = 3, n_steps: int = 14, D: int = 9,
                   E: int = 1) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Ys [n_steps + 1, D], Us [n_steps, E]: a damped 2-D oscillator driven by sinusoids, lifted
    to D outputs by a fixed tanh map, with small noise; one constant output column."""
    rng = np.random.default_rng(seed)
    lift = rng.normal(size=(2, D))
    A = np.array([[0.95, 0.2], [-0.2, 0.95]])
    Ys, Us = [], []
    for _ in range(n_sequences):
        t = np.arange(n_steps)[:, None]
        U = 0.5 * np.sin(0.4 * t + rng.uniform(0, 2 * np.pi, size=(1, E)))
        s = np.zeros(2)
        states = [s]
        for u in U:
            s = A @ s + np.array([0.0, 0.3]) * u.sum()
            states.append(s)
        Y = np.tanh(np.stack(states) @ lift) + 0.01 * rng.normal(size=(n_steps + 1, D))
        Y[:, -1] = 0.25  # a constant output column (excluded from L_y, predicted exactly)
        Ys.append(Y)
        Us.append(U)
    return Ys, Us


def np_(value: object) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy().copy()
    return np.asarray(value).copy()


def predictions(model: LatentDynamicsModel, Ys: list[np.ndarray], Us: list[np.ndarray], prefix: str) -> Arrays:
    """Every prediction of a fitted model on fixed inputs."""
    out: Arrays = {}
    rng = np.random.default_rng(123)
    d = model.latent_dim
    E = model.control_dim
    x = rng.normal(size=(5, d))
    u = rng.normal(size=(5, E))
    for name, (mean, var) in (("dynamics", model.dynamics(x, u)),
                              ("decode", model.decode(x))):
        out[f"{prefix}{name}.mean"], out[f"{prefix}{name}.var"] = np_(mean), np_(var)
    U = np.stack([U_p[:8] for U_p in Us])
    X, Y = model.rollout(U)
    out[f"{prefix}rollout.X"], out[f"{prefix}rollout.Y"] = X, Y
    Xs, Ys_s = model.rollout(U, n_samples=3, seed=5)
    out[f"{prefix}rollout_samples.X"], out[f"{prefix}rollout_samples.Y"] = Xs, Ys_s
    Xl, _ = model.rollout(U[:1], x0=x[0], return_Y=False)
    out[f"{prefix}rollout_latent.X"] = Xl
    mean, var = model.predict(Us[0], return_var=True)
    out[f"{prefix}predict.mean"], out[f"{prefix}predict.var"] = mean, var
    Y_query = Ys[1][:6] + 0.02 * rng.normal(size=Ys[1][:6].shape)
    out[f"{prefix}encode"] = np_(model.encode(Y_query))
    out[f"{prefix}encode.prior"] = np_(model.encode(Y_query, x_prior=x[:1].repeat(6, 0),
                                                   prior_var=0.5))
    out[f"{prefix}encode.starts"] = np_(model.encode(Y_query, n_starts=2, max_iter=20))
    out[f"{prefix}x0"] = model.x0
    out[f"{prefix}Y_mean"] = model.Y_mean
    for p, X_p in enumerate(model.latent_trajectories):
        out[f"{prefix}latent_trajectories.{p}"] = X_p
    return out


def fit_record(model: LatentDynamicsModel, Ys: list[np.ndarray], Us: list[np.ndarray] | None, **fit_kwargs: object) -> Arrays:
    """Fit, then record the fit, the predictions and a save -> load round trip."""
    if isinstance(model, CGPDM):
        fit_kwargs = {"progress": False, **fit_kwargs}
    model.fit(Ys, Us, **fit_kwargs)
    out: Arrays = {
        "loss_history": np.asarray(model.loss_history, dtype=np.float64),
        "validation_history": np.asarray(model.validation_history, dtype=np.float64).reshape(-1, 2),
        "n_loss_evaluations": np.asarray(model.n_loss_evaluations),
    }
    if isinstance(model, CGPDM):
        out.update({f"param.{k}": np_(v) for k, v in model.state_dict().items()})
        out.update({f"hyper.{k}": np_(v) for k, v in model.hyperparameters().items()})
        L_y, L_x = model.loss_terms()
        out["loss_terms"] = np.array([float(L_y.detach()), float(L_x.detach())])
        out["n_hyperparameters"] = np.asarray(model.n_hyperparameters())
    else:
        A, B, c = model.coefficients
        out.update({"coef.A": A, "coef.B": B, "coef.c": c, "components": model.components})
    if Us is None:  # plain GPDM: [T, 0] controls for the predictions
        Us = [np.zeros((len(Y) - 1, 0)) for Y in Ys]
    out.update(predictions(model, Ys, Us, ""))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.cgpdm"
        model.save(path)
        body = read_payload(path)
        out.update({f"file.{k}": np_(v) for k, v in body["tensors"].items()})
        out["file.config"] = np.asarray(repr(sorted(body["config"].items())))
        out["file.history"] = np.asarray(repr(sorted(body["history"].items())))
        reloaded = type(model).load(path)
        via_load_model = load_model(path)
        out.update(predictions(reloaded, Ys, Us, "loaded."))
        out["load_model.rollout.Y"] = via_load_model.rollout(np.stack([U_p[:8] for U_p in Us]))[1]
    return out


def cases() -> dict[str, Callable[[], Arrays]]:
    Ys, Us = synthetic_data(0)
    Yv, Uv = synthetic_data(1, n_sequences=2)

    def cgpdm_case(structure: str, **kwargs: object) -> Callable[[], Arrays]:
        model_kwargs = {k: kwargs.pop(k) for k in ("dynamics_noise_floor", "balance") if k in kwargs}
        return lambda: fit_record(CGPDM(2, structure, seed=3, **model_kwargs), Ys, Us, max_iter=12, **kwargs)

    return {
        "cgpdm.naive.auto": cgpdm_case("naive"),
        "cgpdm.naive.latents": cgpdm_case("naive", optimise_latents=True),
        "cgpdm.advanced.auto": cgpdm_case("advanced"),
        "cgpdm.advanced.fixed": cgpdm_case("advanced", optimise_latents=False),
        "cgpdm.advanced.validation": cgpdm_case("advanced", validation=(Yv, Uv), validation_every=3, patience=2),
        "cgpdm.naive.floor_warmup": cgpdm_case("naive", dynamics_noise_floor=0.3, balance=1.0,
                                               optimise_latents=True, latent_warmup=4),
        "cgpdm.advanced.floor": cgpdm_case("advanced", dynamics_noise_floor=1.0, tol=1e-3),
        "cgpdm.advanced.init_only": lambda: fit_record(CGPDM(2, "advanced", seed=3), Ys, Us, max_iter=0),
        "pca_linear": lambda: fit_record(PCALinear(2, seed=3), Ys, Us, validation=(Yv, Uv)),
        "pca_linear.no_controls": lambda: fit_record(PCALinear(3, seed=1), Ys, None),
    }


def run_all() -> dict[str, Arrays]:
    torch.set_num_threads(1)  # one BLAS thread: reductions in a fixed order
    return {name: make() for name, make in cases().items()}


def flatten(results: dict[str, Arrays]) -> Arrays:
    return {f"{case}/{key}": value for case, arrays in results.items() for key, value in arrays.items()}


def compare(stored: Arrays, results: dict[str, Arrays]) -> bool:
    """Print a table (case, arrays, equal, differing/missing) and return whether all are identical."""
    rows, ok = [], True
    new = flatten(results)
    for case in results:
        keys = sorted({k for k in stored if k.startswith(case + "/")} | {k for k in new if k.startswith(case + "/")})
        bad = [k.split("/", 1)[1] for k in keys
               if k not in stored or k not in new or stored[k].dtype != new[k].dtype
               or not np.array_equal(stored[k], new[k])]
        ok &= not bad
        rows.append((case, len(keys), "yes" if not bad else "NO", ", ".join(bad[:6]) + (" …" if len(bad) > 6 else "")))
    unknown = sorted({k.split("/", 1)[0] for k in stored} - set(results))
    for case in unknown:
        ok = False
        rows.append((case, 0, "NO", "case missing from this run"))
    width = max(len(r[0]) for r in rows)
    print(f"{'case':<{width}}  arrays  identical  differing")
    for case, n, same, bad in rows:
        print(f"{case:<{width}}  {n:>6}  {same:>9}  {bad}")
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--record", type=cli.output_file(), help="write the results of this code to this .npz")
    mode.add_argument("--compare", type=cli.input_file(), help="check this code's results against this .npz")
    args = parser.parse_args(argv)
    results = run_all()
    if args.record is not None:
        args.record.parent.mkdir(parents=True, exist_ok=True)
        np.savez(args.record, **flatten(results))
        print(f"recorded {sum(len(v) for v in results.values())} arrays of {len(results)} cases to {args.record}")
        return 0
    with np.load(args.compare) as stored_file:
        stored = {k: stored_file[k] for k in stored_file.files}
    ok = compare(stored, results)
    print("bit-identical" if ok else "DIFFERENCES FOUND")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
