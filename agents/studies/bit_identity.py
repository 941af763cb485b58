"""Bit identity across a refactoring: fixed-seed runs recorded as arrays, compared bit for bit.

    result = run_bit_identity(BitIdentityConfig())           # every case of :func:`cases`
    write_record(result, Path("outputs/bit_identity_baseline.npz"))
    ...                                                      # change the code
    comparison = compare(read_record(Path("outputs/bit_identity_baseline.npz")), run_bit_identity(BitIdentityConfig()))
    print(report_comparison(comparison)); assert comparison.ok

On fixed seeds and small synthetic data (a seeded random linear-tanh system, generated here with
numpy only), the model cases fit :class:`cgpdm.CGPDM` (naive and advanced, with and without
``optimise_latents``, one with a validation set, one with a dynamics noise floor and a latent
warm-up) and :class:`cgpdm.PCALinear`, and record fitted loss histories, parameters,
hyperparameters, ``dynamics``/``decode`` means and variances, mean and sampled rollouts,
``predict``, ``encode`` (with and without a prior) and a ``save`` -> ``load`` round trip (the
stored file's tensors and the reloaded model's predictions) as arrays (a case's arrays are keyed
``case/name`` in the record).

:func:`compare` checks each array against the stored one (:func:`identical`: dtype, shape and every
byte). The study cases run tiny deterministic versions of the studies of :mod:`agents.studies` and
record what they compute but not their timings (:func:`study_cases` names the studies left out).
The command line is ``scripts/check_bit_identity.py``.
"""

from __future__ import annotations

import dataclasses
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from agents.loop.mbrl import initial_episodes
from agents.model.presets import fit_cloth_model
from agents.studies.adaptation import AdaptationConfig, run_adaptation
from agents.studies.balance import BalanceConfig, run_balance
from agents.studies.every_seed import EverySeedConfig, run_every_seed
from agents.studies.models_benchmark import ModelsBenchmarkConfig, run_models_benchmark
from agents.studies.mpc_benchmark import MPCBenchmarkConfig, run_mpc_benchmark
from agents.studies.policy_study import PolicyStudyConfig, policy_study_rows, run_policy_study
from agents.studies.task_qualification import TaskQualificationConfig, run_task_qualification
from agents.studies.train_agent import TrainAgentConfig, run_train_agent
from cgpdm import CGPDM, LatentDynamicsModel, PCALinear, load_model
from cgpdm.serialization import read_payload
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask
from cloth_gym.utils import atomic_open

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
    """A copy of ``value`` as a numpy array (a tensor detached and moved to the CPU first)."""
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy().copy()
    return np.asarray(value).copy()


def _present(value: np.ndarray | None) -> np.ndarray:
    """``value`` itself; a ValueError for None (a rollout asked for Y returned none)."""
    if value is None:
        raise ValueError("the rollout returned no Y")
    return value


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
    out[f"{prefix}rollout.X"], out[f"{prefix}rollout.Y"] = X, _present(Y)
    Xs, Ys_s = model.rollout(U, n_samples=3, seed=5)
    out[f"{prefix}rollout_samples.X"], out[f"{prefix}rollout_samples.Y"] = Xs, _present(Ys_s)
    Xl, _ = model.rollout(U[:1], x0=x[0], return_Y=False)
    out[f"{prefix}rollout_latent.X"] = Xl
    Y_mean, Y_var = cast(tuple[np.ndarray, np.ndarray], model.predict(Us[0], return_var=True))
    out[f"{prefix}predict.mean"], out[f"{prefix}predict.var"] = Y_mean, Y_var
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


def fit_record(model: CGPDM | PCALinear, Ys: list[np.ndarray], Us: list[np.ndarray] | None, **fit_kwargs: object) -> Arrays:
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
        out["load_model.rollout.Y"] = _present(via_load_model.rollout(np.stack([U_p[:8] for U_p in Us]))[1])
    return out


def model_cases() -> dict[str, Callable[[], Arrays]]:
    """The cgpdm model cases: name -> a function that fits and records (nothing runs until it is called)."""
    Ys, Us = synthetic_data(0)
    Yv, Uv = synthetic_data(1, n_sequences=2)

    def cgpdm_case(structure: str, **kwargs: Any) -> Callable[[], Arrays]:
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


# ---------------------------------------------------------------------------- the studies


TIMED = re.compile(r"(_s|_ms|_seconds)$|^s_per_|^vs_old_default$")
"""Keys of measured times (and time ratios): left out of a study's record, which holds only what a run computes."""


def numbers(value: Any, prefix: str = "") -> Arrays:
    """A study's result as arrays keyed by their path (``rows.0.success``): dicts and dataclasses by field
    (keys matching :data:`TIMED` left out), lists of numbers as one array, other lists by index, numbers
    and strings as 0-d arrays, None as the string ``"None"``, paths as strings."""
    key = prefix or "value"
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        out: Arrays = {}
        for name, item in value.items():
            if not TIMED.search(str(name)):
                out.update(numbers(item, f"{prefix}.{name}" if prefix else str(name)))
        return out
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(v, (int, float, np.number)) for v in value):
            return {key: np.asarray(value)}
        return {k: v for i, item in enumerate(value) for k, v in numbers(item, f"{prefix}.{i}").items()}
    if isinstance(value, np.ndarray):
        return {key: value.copy()}
    if value is None or isinstance(value, Path):
        return {key: np.asarray(str(value))}
    return {key: np.asarray(value)}


TINY_RECIPE: dict[str, Any] = {"episodes": 1, "latent_dims": (3,), "check_episodes": 1, "refits": 1, "max_iter": 10,
                               "policy": {"iterations": 2, "batch_size": 8, "eval_goals": 4, "eval_every": 1}}
"""A checked recipe (:class:`agents.loop.recipe.RecipeConfig` fields) that runs in seconds."""


def policy_study_case(out_dir: Path) -> Arrays:
    """:mod:`agents.studies.policy_study`: one seed, one goal, one episode of each kind, one policy iteration,
    no ablations, branches or PPO; every stage's numbers and the table's rows."""
    result = run_policy_study(PolicyStudyConfig(seeds=(0,), goals=1, episodes=1, ppo_steps=0, policy_iterations=1,
                                                ablations=False, branch_fraction=0.0, out_dir=out_dir))
    return {**numbers(result.by_stage, "by_stage"), **numbers(policy_study_rows(result), "table")}


def models_benchmark_case(out_dir: Path) -> Arrays:
    """:mod:`agents.studies.models_benchmark`: R = 60°, 3 + 1 + 2 trajectories of 20 steps, d = 3, 3 L-BFGS
    iterations, 2 samples; the scores of every model and the selection (not its fit times)."""
    result = run_models_benchmark(ModelsBenchmarkConfig(
        ranges=(60.0,), train=3, val=1, test=2, n_steps=20, dims=(3,), structures=("advanced",), max_iter=3,
        samples=2, scaling=(4,), scaling_iters=1, progress=False))
    ranges = [{"R": r.R, "scores": r.scores, "selected": r.selected_label} for r in result.ranges]
    return {**numbers(ranges, "ranges"), **numbers(result.scale_rows, "scale_rows")}


def balance_case(out_dir: Path) -> Arrays:
    """:mod:`agents.studies.balance`: one seed, 2 + 1 training/validation sequences of a pool of 3, 2 test
    sequences, λ = 1, 3 L-BFGS iterations; every fit's curves and the PCA + linear baseline."""
    result = run_balance(BalanceConfig(seeds=1, n_train=2, n_val=1, n_test=2, pool=3, max_iter=3, eval_every=1,
                                       val_every=1, balances=("1",), structures=("advanced",), progress=False))
    return {**numbers(result.runs, "runs"), **numbers(result.baseline, "baseline")}


def mpc_benchmark_case(out_dir: Path) -> Arrays:
    """:mod:`agents.studies.mpc_benchmark`: a CGPDM ClothModel fitted (5 iterations) on 1 + 1 true episodes,
    two planner rows on one goal and the filter table on one episode; success, distances, speeds and
    reconstruction errors (not the times)."""
    env = ClothDeadlineTransportEnv(task=DeadlineTransportTask())
    data = initial_episodes(env, 1, 0)
    env.close()
    fit_cloth_model(data.Ys, data.Us, kind="cgpdm", latent_dim=3, max_iter=5, seed=0).save(out_dir / "model.pt")
    result = run_mpc_benchmark(MPCBenchmarkConfig(
        model=out_dir / "model.pt", goals=1, reference_goals=1, timing_episodes=1, rounds=1, filter_episodes=1,
        settings=("cem-32x3/1 warm, linear", "mpc_agent()")))
    return {**numbers(result.rows, "rows"), **numbers(result.filter_rows, "filter_rows"),
            "model_note": np.asarray(result.model_note)}


def every_seed_case(out_dir: Path) -> Arrays:
    """:mod:`agents.studies.every_seed`: the checked recipe (:data:`TINY_RECIPE`) on one seed, one goal."""
    return numbers(run_every_seed(EverySeedConfig(seeds=(0,), goals=1, recipe=TINY_RECIPE, out_dir=out_dir)).rows,
                   "rows")


def task_qualification_case(out_dir: Path) -> Arrays:
    """:mod:`agents.studies.task_qualification`: two goals, two move durations, the planner's model fitted on
    1 + 1 episodes, 16 CEM samples, one iteration; every row and every episode's finals."""
    result = run_task_qualification(TaskQualificationConfig(goals=2, fractions=(0.3, 0.5), train_episodes=1,
                                                            n_samples=16, n_iters=1), echo=lambda text: None)
    batches = {name: {"final_distance": b.final_distance, "final_speed": b.final_speed, "success": b.success}
               for name, b in result.batches.items()}
    return {**numbers(result.rows, "rows"), **numbers(batches, "batches")}


def adaptation_case(out_dir: Path) -> Arrays:
    """:mod:`agents.studies.adaptation`: the smaller cloth, one seed, one goal, both budgets tiny
    (:data:`TINY_RECIPE` with 1 and 2 episodes of each kind); every row of both studies."""
    tiny = {key: value for key, value in TINY_RECIPE.items() if key != "episodes"}
    result = run_adaptation(AdaptationConfig(seeds=(0,), variants=("smaller",), goals=1, out_dir=out_dir,
                                             adapted={**tiny, "episodes": 1}, ceiling={**tiny, "episodes": 2}))
    return numbers({variant: {budget: study.rows for budget, study in budgets.items()}
                    for variant, budgets in result.studies.items()}, "studies")


def train_agent_case(out_dir: Path) -> Arrays:
    """:mod:`agents.studies.train_agent`: a LatentPolicy trained 2 iterations in a PCALinear model of 1 + 1
    episodes, judged on one goal; the table's rows."""
    config = TrainAgentConfig(iterations=2, goals=1, train_episodes=1, inner="pca", out_dir=out_dir)
    return numbers(run_train_agent(config, echo=lambda text: None).rows, "rows")


def study_cases() -> dict[str, Callable[[Path], Arrays]]:
    """The study cases: name -> a function of a fresh empty folder (its cache and files) that runs a tiny
    deterministic version of the study in seconds and returns its numbers (:func:`numbers`: no timings).

    Not covered: :mod:`agents.studies.env_benchmark` (every number it reports is a measured time or rate),
    :mod:`agents.studies.compare_agents` (about 30 s at its smallest settings: its table trains a LatentPolicy
    for LatentPolicyConfig's 200 iterations, which no field of its config shrinks, PPO in 512 surrogate envs
    and SAC on the true sim) and :mod:`agents.studies.quickstart` (about 30 s without its agent part: 16
    simulated oscillations of 100 steps and a CGPDM fit at the default iterations, with no smaller setting;
    tests/test_docs.py checks its summary against docs/quickstart_output.md). Nor are the benchmarks whose cases
    run in subprocesses (:mod:`agents.studies.cgpdm_benchmark`, :mod:`agents.studies.scale_benchmark`): beside
    their timings they compute CGPDM fits, the model cases' kind (their SparseCGPDM fits are not recorded)."""
    return {"study.policy_study": policy_study_case, "study.models_benchmark": models_benchmark_case,
            "study.balance": balance_case, "study.mpc_benchmark": mpc_benchmark_case,
            "study.every_seed": every_seed_case, "study.adaptation": adaptation_case,
            "study.task_qualification": task_qualification_case, "study.train_agent": train_agent_case}


def _in_temporary_folder(case: Callable[[Path], Arrays]) -> Callable[[], Arrays]:
    def run() -> Arrays:
        with tempfile.TemporaryDirectory(prefix="bit_identity_") as tmp:
            return case(Path(tmp))
    return run


def cases() -> dict[str, Callable[[], Arrays]]:
    """Every case, the model cases (:func:`model_cases`) then the studies (:func:`study_cases`, each in a fresh
    temporary folder): name -> a function that runs it and returns its arrays."""
    return {**model_cases(), **{name: _in_temporary_folder(case) for name, case in study_cases().items()}}


@dataclass(frozen=True)
class BitIdentityConfig:
    """Settings of :func:`run_bit_identity`: the names of :func:`cases` to run (None: every case)."""

    cases: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.cases is not None:
            object.__setattr__(self, "cases", tuple(self.cases))
            unknown = sorted(set(self.cases) - set(case_names()))
            if unknown:
                raise ValueError(f"unknown cases {unknown}; known: {case_names()}")


@dataclass
class BitIdentityResult:
    """Per case (in :func:`cases` order) its recorded arrays."""

    config: BitIdentityConfig
    arrays: dict[str, Arrays]

    @property
    def n_arrays(self) -> int:
        return sum(len(v) for v in self.arrays.values())


def case_names() -> list[str]:
    """Every case's name, in run order."""
    return list(cases())


def run_bit_identity(config: BitIdentityConfig) -> BitIdentityResult:
    """Run the chosen cases on one torch thread (reductions in a fixed order; the setting is restored after)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        chosen = cases()
        names = list(chosen) if config.cases is None else [n for n in chosen if n in config.cases]
        return BitIdentityResult(config, {name: chosen[name]() for name in names})
    finally:
        torch.set_num_threads(previous)


def flatten(results: dict[str, Arrays]) -> Arrays:
    """``{case: {name: array}}`` -> ``{"case/name": array}`` (the record's layout)."""
    return {f"{case}/{key}": value for case, arrays in results.items() for key, value in arrays.items()}


def record_path(path: Path) -> Path:
    """Where :func:`write_record` writes ``path``: with ``.npz`` appended unless it ends in it (as ``np.savez``)."""
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def write_record(result: BitIdentityResult, path: Path) -> Path:
    """Every array of ``result`` as one ``.npz`` (:func:`flatten` keys), atomically; the path written."""
    target = record_path(Path(path))
    with atomic_open(target, "wb") as handle:
        arrays: dict[str, Any] = flatten(result.arrays)
        np.savez(handle, **arrays)
    return target


def read_record(path: Path) -> Arrays:
    """A record written by :func:`write_record`: ``{"case/name": array}``."""
    with np.load(path) as stored:
        return {key: stored[key] for key in stored.files}


@dataclass
class Comparison:
    """Per case (run cases first, then stored cases this run lacks): (case, arrays, identical, differing names)."""

    rows: list[tuple[str, int, bool, list[str]]]

    @property
    def ok(self) -> bool:
        return all(same for _, _, same, _ in self.rows)


def identical(a: np.ndarray, b: np.ndarray) -> bool:
    """Same dtype, same shape and the same bytes (so NaN equals a NaN of the same bits, and −0.0 differs from 0.0)."""
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def compare(stored: Arrays, result: BitIdentityResult) -> Comparison:
    """Each case's arrays against the record ``stored``: an array differs when it is missing on either side or
    not :func:`identical`; a case the record lacks, and a stored case this run lacks (only when every case ran),
    are differences."""
    rows = []
    new = flatten(result.arrays)
    for case in result.arrays:
        keys = sorted({k for k in stored if k.startswith(case + "/")} | {k for k in new if k.startswith(case + "/")})
        bad = [k.split("/", 1)[1] for k in keys if k not in stored or k not in new or not identical(stored[k], new[k])]
        if not any(k in stored for k in keys):
            bad = ["case missing from the record"]  # a case newer than the record: record again
        rows.append((case, len(keys), not bad, bad))
    if result.config.cases is None:
        for case in sorted({k.split("/", 1)[0] for k in stored} - set(result.arrays)):
            rows.append((case, 0, False, ["case missing from this run"]))
    return Comparison(rows)


def report_comparison(comparison: Comparison) -> str:
    """The table: one line per case (arrays, identical, the first six differing names)."""
    width = max(len(case) for case, *_ in comparison.rows)
    lines = [f"{'case':<{width}}  arrays  identical  differing"]
    for case, n, same, bad in comparison.rows:
        shown = ", ".join(bad[:6]) + (" …" if len(bad) > 6 else "")
        lines.append(f"{case:<{width}}  {n:>6}  {'yes' if same else 'NO':>9}  {shown}")
    return "\n".join(lines)
