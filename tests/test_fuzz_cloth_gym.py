"""Property-based fuzz of cloth_gym's public entry points (Hypothesis).

Every input either works or raises the documented exception type (ValueError, or TypeError
for a wrong kind of object) whose message names the argument; numpy's or Python's internal
wording ("could not convert string to float", "too many values to unpack", ...) never
reaches the user, and a refused input leaves the object usable.

Covered: ClothConfig fields (validation in-process; simulator construction and stepping of
validated configs in a worker subprocess, since PyBullet can segfault or hang), env actions,
reset seeds and options, compute_reward, TransportTask arguments, the oscillation-law
functions, CSV folders and ``.npz`` files with fuzzed content, folder names.

Default run: a few hundred cheap examples plus 3 simulated configs (about 1 s each).
``python -m pytest tests/test_fuzz_cloth_gym.py -m slow`` runs the long variant (many
configs over the whole documented ranges, each with a time limit).
"""

from __future__ import annotations

import json
import math
import queue
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import cloth_gym.sim.config as config_module
from cloth_gym import ClothDynamicsEnv, ClothTransportEnv, TransportTask
from cloth_gym.controls import OscillationParams, OscillationPolicy, oscillation_controls, sample_oscillation_params
from cloth_gym.data import ClothDataset, export_csv, load_csv, load_dataset, parse_csv_folder_name, save_dataset
from cloth_gym.sim import ClothConfig

NOISE = (
    "could not convert", "too many values", "not enough values", "inhomogeneous", "setting an array element",
    "unsupported operand", "not supported between", "object of type", "has no attribute", "invalid literal",
    "ufunc", "unhashable", "is not iterable", "cannot be interpreted",
)
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MESH_DIM = 192


def assert_clean(error: BaseException, *names: str) -> None:
    """The message names one of ``names`` and carries no internal numpy/Python wording."""
    message = str(error)
    assert any(name in message for name in names), f"{type(error).__name__}: {message!r} names none of {names}"
    assert not any(noise in message for noise in NOISE), f"internal wording leaked: {message!r}"


# ----------------------------------------------------------------------------- value strategies
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
junk_no_huge_ints = st.one_of(
    st.none(), st.booleans(), st.text(max_size=5), st.binary(max_size=4),
    st.complex_numbers(max_magnitude=1e3), st.just(complex("nan+1j")), st.just(float("nan")), st.just(float("inf")),
    st.just(-float("inf")), st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
)
huge_ints = st.integers(min_value=-(10**400), max_value=10**400)  # beyond float range too
junk_scalars = st.one_of(junk_no_huge_ints, huge_ints)
any_array = hnp.arrays(
    dtype=st.one_of(hnp.floating_dtypes(), hnp.integer_dtypes(), hnp.complex_number_dtypes(), hnp.boolean_dtypes(),
                    hnp.unicode_string_dtypes(max_len=3)),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, max_side=4),
)
nested_junk = st.recursive(st.one_of(finite, junk_scalars), lambda inner: st.lists(inner, max_size=4), max_leaves=8)


def _is_real_number(x: Any) -> bool:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def bad_vector(n: int) -> st.SearchStrategy:
    """Things that are not n finite real numbers."""
    return st.one_of(
        junk_scalars,
        st.lists(finite, max_size=5).filter(lambda v: len(v) != n),
        st.lists(st.one_of(junk_scalars, finite), min_size=n, max_size=n).filter(
            lambda v: not all(_is_real_number(x) for x in v)),
        any_array.filter(lambda a: not (a.shape == (n,) and a.dtype.kind in "iuf" and np.all(np.isfinite(a)))),
        # nested lists may happen to be n real numbers, i.e. a valid vector
        nested_junk.filter(lambda v: not (isinstance(v, list) and len(v) == n and all(map(_is_real_number, v)))),
    )


# ----------------------------------------------------------------------------- actions, seeds, options
@pytest.fixture(scope="module")
def transport_env():
    env = ClothTransportEnv(episode_steps=1000)
    env.reset(seed=0)
    yield env
    env.close()


def _good_action() -> st.SearchStrategy:
    bound = st.floats(-1.0, 1.0)
    return st.one_of(
        st.tuples(bound, bound),
        st.lists(bound, min_size=2, max_size=2),
        hnp.arrays(st.sampled_from([np.float32, np.float64, np.int8, np.int64]), (2,), elements=st.integers(-1, 1)),
    )


@FAST
@given(action=_good_action())
def test_fuzz_valid_actions_move_the_hands_by_the_clipped_action(transport_env, action):
    before = transport_env.sim.ee_position
    obs, reward, terminated, truncated, info = transport_env.step(action)
    expected = np.clip(np.asarray(action, dtype=np.float64), -0.1, 0.1)
    np.testing.assert_allclose(transport_env.sim.ee_position[1:] - before[1:], expected, atol=1e-9)
    assert obs in transport_env.observation_space and np.isfinite(reward)
    if truncated:
        transport_env.reset(seed=0)


@settings(max_examples=150, deadline=None)
@given(action=bad_vector(2))
def test_fuzz_bad_actions_raise_value_error_naming_action(transport_env, action):
    steps = transport_env.elapsed_steps
    with pytest.raises(ValueError) as caught:
        transport_env.step(action)
    assert_clean(caught.value, "action")
    assert transport_env.elapsed_steps == steps  # refused without side effects


@FAST
@given(seed=st.one_of(junk_scalars, finite, st.integers(max_value=-1)), options=st.none())
def test_fuzz_bad_seeds_are_named(transport_env, seed, options):
    assume(seed is not None and not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0))
    with pytest.raises(ValueError) as caught:
        transport_env.reset(seed=seed)
    assert_clean(caught.value, "seed")


@settings(max_examples=30, deadline=None)
@given(
    keys=st.lists(st.one_of(st.text(max_size=12), st.integers(), st.just("goal_offset")), max_size=3, unique=True),
    offset=st.one_of(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)), bad_vector(2),
                     st.tuples(finite, finite)),
)
def test_fuzz_reset_options(transport_env, keys, offset):
    options = {key: offset for key in keys}
    valid_offset = (
        isinstance(offset, tuple) and len(offset) == 2 and all(isinstance(v, float) for v in offset)
        and all(math.isfinite(v) and abs(v) <= 0.3 for v in offset)
    )
    if set(keys) <= {"goal_offset"} and (not keys or valid_offset):
        _, info = transport_env.reset(seed=1, options=options)
        if keys:
            np.testing.assert_allclose(info["goal_offset"], offset, atol=1e-7)
        return
    with pytest.raises(ValueError) as caught:
        transport_env.reset(seed=1, options=options)
    assert_clean(caught.value, "reset option", "goal_offset")


@FAST
@given(achieved=st.one_of(bad_vector(MESH_DIM), hnp.arrays(np.float64, hnp.array_shapes(max_dims=3, max_side=5))))
def test_fuzz_compute_reward_arguments(transport_env, achieved):
    desired = np.zeros(MESH_DIM)
    try:
        reward = transport_env.compute_reward(achieved, desired, None)
    except ValueError as error:
        assert_clean(error, "achieved_goal", "desired_goal")
        return
    assert np.shape(reward) == np.shape(achieved)[:-1]


ENV_ARGUMENTS = {
    "episode_steps": st.one_of(st.integers(1, 200), junk_scalars, finite),
    "action_dims": st.one_of(st.sampled_from(["yz", "xyz"]), junk_scalars, st.lists(st.text(max_size=2), max_size=2)),
    "max_delta": st.one_of(st.floats(1e-3, 1.0), junk_scalars, finite),
    "render_mode": st.one_of(st.none(), st.just("rgb_array"), junk_scalars, st.lists(st.none(), max_size=1)),
    "render_size": st.one_of(st.tuples(st.integers(1, 64), st.integers(1, 64)), bad_vector(2)),
    "config": st.one_of(st.none(), junk_scalars),
}


@settings(max_examples=40, deadline=None)
@given(name=st.sampled_from(sorted(ENV_ARGUMENTS)), data=st.data())
def test_fuzz_env_constructor_arguments(name, data):
    value = data.draw(ENV_ARGUMENTS[name], label=name)
    try:
        env = ClothDynamicsEnv(**{name: value})
    except (ValueError, TypeError) as error:
        assert_clean(error, name)
        return
    try:
        obs, _ = env.reset(seed=0)
        assert obs in env.observation_space
        obs, *_ = env.step(env.action_space.sample())
        assert obs in env.observation_space
    finally:
        env.close()


COLLECTION_ARGUMENTS = {
    "ranges_deg": st.one_of(st.text(max_size=3), junk_scalars, st.lists(st.one_of(junk_no_huge_ints, st.floats(max_value=-1e-9), st.integers(max_value=-1),
                                                  st.integers(min_value=2**1024)), min_size=1, max_size=2), st.just([])),
    "n_trajectories": st.one_of(junk_no_huge_ints, st.integers(max_value=0), st.floats(0.5, 3.5)),
    "seed": st.one_of(junk_no_huge_ints, st.integers(max_value=-1), st.floats(0.5, 3.5)),
    "n_steps": st.one_of(junk_no_huge_ints, st.integers(max_value=0), st.floats(0.5, 3.5)),
    # not junk_scalars: its huge_ints include small positive ints, which are valid amplitudes
    "amplitude": st.one_of(junk_no_huge_ints, st.integers(min_value=2**1024), st.integers(max_value=0),
                           st.floats(max_value=0.0)),
    "frequency_range": st.one_of(bad_vector(2), st.tuples(st.floats(1, 2), st.floats(0.01, 0.99))),
    "config": st.one_of(st.text(max_size=3), st.dictionaries(st.text(max_size=3), st.floats(), max_size=2), st.integers()),
    "workers": st.one_of(st.integers(max_value=0), st.floats(0.5, 3.5), st.text(max_size=2)),
    "progress": st.one_of(st.integers(), st.text(max_size=2), st.none()),
}


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(COLLECTION_ARGUMENTS)), data=st.data())
def test_fuzz_collect_datasets_refuses_bad_arguments_before_simulating(name, data):
    from cloth_gym.data import collect_datasets

    value = data.draw(COLLECTION_ARGUMENTS[name], label=name)
    kwargs = {"ranges_deg": [30.0], "n_trajectories": 1, "n_steps": 1, "workers": 1, "progress": False, name: value}
    with pytest.raises((ValueError, TypeError)) as caught:
        collect_datasets(**kwargs)
    assert_clean(caught.value, name)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(Y=st.one_of(bad_vector(MESH_DIM), hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=3, max_side=4))),
       times=st.one_of(st.lists(st.integers(-2, 6), max_size=3), junk_scalars, st.lists(junk_scalars, max_size=2)),
       dt=st.one_of(st.just(0.05), junk_scalars, finite))
def test_fuzz_plot_arguments_are_checked_before_drawing(data_dir, Y, times, dt, monkeypatch):
    from matplotlib.figure import Figure

    from cloth_gym.plotting import plot_mesh_frames

    drawn = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *args, **kwargs: drawn.append(True))  # no rendering cost
    try:
        plot_mesh_frames(Y, times, data_dir / "plot.png", dt=dt)
    except (ValueError, TypeError) as error:
        assert_clean(error, "Y", "times", "dt", "mesh dimension")
        assert not drawn
        return
    assert drawn


# ----------------------------------------------------------------------------- task and control arguments
@FAST
@given(goal_range=st.one_of(st.tuples(st.floats(0, 1), st.floats(0, 1)), bad_vector(2), st.tuples(finite, finite)),
       threshold=st.one_of(st.floats(1e-6, 1.0), junk_scalars, finite))
def test_fuzz_transport_task_arguments(goal_range, threshold):
    try:
        task = TransportTask(goal_range=goal_range, success_threshold=threshold)
    except (ValueError, TypeError) as error:
        assert_clean(error, "goal_range", "success_threshold")
        return
    assert all(math.isfinite(r) and r >= 0 for r in task.goal_range) and task.success_threshold > 0
    offset = task.sample_goal_offset(np.random.default_rng(0))
    assert np.all(np.abs(offset) <= np.asarray(task.goal_range))


@FAST
@given(gamma=st.one_of(finite, junk_scalars), f_y=st.one_of(st.floats(0, 2), junk_scalars, finite),
       n_steps=st.one_of(st.integers(0, 50), junk_scalars, finite), dt=st.one_of(st.floats(1e-3, 1.0), junk_scalars),
       amplitude=st.one_of(st.floats(0, 1), junk_scalars, finite))
def test_fuzz_oscillation_law_arguments(gamma, f_y, n_steps, dt, amplitude):
    try:
        params = OscillationParams(gamma=gamma, f_y=f_y, f_z=0.4)
        U = oscillation_controls(params, n_steps, dt=dt, amplitude=amplitude)
        policy = OscillationPolicy(params, dt=dt, amplitude=amplitude)
    except (ValueError, TypeError) as error:
        assert_clean(error, "gamma", "f_y", "n_steps", "dt", "amplitude")
        return
    assert U.shape == (n_steps, 2) and np.all(np.isfinite(U)) and np.all(np.abs(U) <= amplitude * (1 + 1e-12))
    assert np.all(np.isfinite(policy(None)))


@FAST
@given(range_deg=st.one_of(st.floats(0, 360), junk_scalars, finite),
       frequency_range=st.one_of(st.tuples(st.floats(0.01, 1), st.floats(1, 2)), bad_vector(2), st.tuples(finite, finite)),
       rng=st.one_of(st.just("generator"), junk_scalars))
def test_fuzz_sample_oscillation_params_arguments(range_deg, frequency_range, rng):
    generator = np.random.default_rng(0) if rng == "generator" else rng
    try:
        params = sample_oscillation_params(generator, range_deg, frequency_range)
    except (ValueError, TypeError) as error:
        assert_clean(error, "rng", "range_deg", "frequency_range")
        return
    assert abs(params.gamma) <= np.deg2rad(range_deg) / 2 + 1e-12


# ----------------------------------------------------------------------------- data files
@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_data")


_counter = iter(range(10**9))
csv_field = st.one_of(
    finite.map(repr), st.sampled_from(["", " ", "nan", "inf", "-inf", "1e999", "abc", "0x10", "1_000", "１", "\x00", "1,5", "\t2"]),
    st.text(max_size=4),
)
csv_text = st.one_of(
    st.lists(st.lists(csv_field, min_size=1, max_size=7).map(",".join), max_size=4).map("\n".join),
    st.text(max_size=50),
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(state=st.one_of(csv_text, st.binary(max_size=40).map(lambda b: b)), inputs=csv_text, n_side=st.sampled_from([2, 3]))
def test_fuzz_csv_content(data_dir, state, inputs, n_side):
    folder = data_dir / f"f{next(_counter)}" / f"{n_side}x{n_side}_rng_swing_30_deg"
    folder.mkdir(parents=True)
    state_path = folder / "state_samples_rng_swing_0.csv"
    state_path.write_bytes(state if isinstance(state, bytes) else state.encode("utf-8", "surrogatepass"))
    (folder / "input_samples_rng_swing_0.csv").write_text(inputs, encoding="utf-8", errors="surrogatepass")
    try:
        dataset = load_csv(folder)
    except ValueError as error:
        assert_clean(error, "samples_rng_swing_0.csv")
        return
    assert np.all(np.isfinite(dataset.Y)) and dataset.Y.shape[2] == 3 * n_side**2 and dataset.U.shape[2] == 3


@FAST
@given(name=st.one_of(st.text(max_size=30), st.from_regex(r"\A\d{1,3}x\d{1,3}_rng_swing_\d{1,4}(\.\d{1,3})?_deg\Z")))
def test_fuzz_csv_folder_names(name):
    try:
        n_side, range_deg = parse_csv_folder_name(name)
    except ValueError as error:
        assert_clean(error, "folder name")
        return
    assert n_side >= 2 and math.isfinite(range_deg) and range_deg >= 0


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(manifest=st.one_of(st.text(max_size=30), st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.text(max_size=5)),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.sampled_from(
        ["files", "format", "version", "bytes", "sha256", "state_samples_rng_swing_0.csv"]), inner, max_size=4)),
    max_leaves=10).map(json.dumps)))
def test_fuzz_export_manifests(data_dir, manifest):
    root = data_dir / f"m{next(_counter)}"
    folder = export_csv(_small_dataset(), root)
    (folder / "manifest.json").write_text(manifest)
    with pytest.raises(ValueError) as caught:
        load_csv(folder)
    assert_clean(caught.value, "manifest.json")


def _small_dataset() -> ClothDataset:
    rng = np.random.default_rng(0)
    return ClothDataset(
        Y=rng.standard_normal((2, 3, 12)), U=rng.standard_normal((2, 3, 2)), gamma=np.zeros(2), f_y=np.zeros(2),
        f_z=np.zeros(2), unstable=np.zeros(2, dtype=bool), range_deg=30.0, seed=1, config={"a": 1},
    )


NPZ_KEYS = ("format_version", "Y", "U", "gamma", "f_y", "f_z", "unstable", "range_deg", "seed", "config_json")


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(NPZ_KEYS), value=st.one_of(any_array, st.sampled_from(
    [np.float64(np.nan), np.float64(3.0), np.array("[1]"), np.array('"x"'), np.array("{}"), np.zeros((2, 3, 12), np.float16)])))
def test_fuzz_npz_members(data_dir, key, value):
    path = data_dir / f"d{next(_counter)}.npz"
    arrays = {name: item for name, item in np.load(save_dataset(_small_dataset(), path)).items()}
    arrays[key] = value
    np.savez(path, **arrays)
    try:
        dataset = load_dataset(path)
    except ValueError as error:
        assert_clean(error, key, "format_version")
        return
    assert dataset.Y.dtype == np.float64 and np.all(np.isfinite(dataset.Y)) and isinstance(dataset.config, dict)
    assert dataset.seed is None or dataset.seed >= 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300), cut=st.integers(0, 4000))
def test_fuzz_npz_bytes(data_dir, data, cut):
    good = save_dataset(_small_dataset(), data_dir / f"g{next(_counter)}.npz").read_bytes()
    for blob in (data, good[:cut], good[:cut] + data):
        path = data_dir / f"b{next(_counter)}.npz"
        path.write_bytes(blob)
        try:
            load_dataset(path)
        except ValueError as error:
            assert_clean(error, path.name)


# ----------------------------------------------------------------------------- ClothConfig: validation
DEFAULTS = {f: getattr(ClothConfig(), f) for f in ClothConfig.field_names()}
NUMERIC_FIELDS = [f for f, v in DEFAULTS.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
RANGES = getattr(config_module, "FIELD_RANGES", {})


def _wild_value(field: str) -> st.SearchStrategy:
    magnitude = st.floats(-15, 15).map(lambda e: 10.0**e)
    signed = st.tuples(magnitude, st.sampled_from([1.0, -1.0])).map(lambda t: t[0] * t[1])
    # Integers beyond float range are left to test_config_integers_beyond_float_range (a known defect).
    wild = st.one_of(signed, st.sampled_from([0.0, -0.0, 1e300, -1e300, 5e-324]), junk_no_huge_ints)
    if isinstance(DEFAULTS[field], int):
        wild = st.one_of(wild, st.integers(-(10**6), 10**6))
    return wild


@st.composite
def config_changes(draw, in_range: bool, cheap: bool = False) -> dict[str, Any]:
    """A few fields changed from the defaults: anywhere (``in_range=False``) or inside the
    documented ranges (log-uniform where the range spans decades)."""
    fields = draw(st.lists(st.sampled_from(NUMERIC_FIELDS + ["initial_ee_position", "damping_all_directions"]),
                           min_size=1, max_size=4, unique=True))
    changes = {}
    for field in fields:
        if field == "initial_ee_position":
            changes[field] = draw(st.one_of(st.tuples(finite, finite, finite), bad_vector(3).filter(_no_huge_int)))
        elif field == "damping_all_directions":
            changes[field] = draw(st.one_of(st.booleans(), junk_scalars))
        elif in_range and field in RANGES:
            changes[field] = draw(_in_range_value(field, cheap))
        else:
            changes[field] = draw(_wild_value(field))
    return changes


def _no_huge_int(value: Any) -> bool:
    """Integers beyond float range are left to test_config_integers_beyond_float_range (a known defect)."""
    items = value if isinstance(value, (list, tuple)) else [value]
    return not any(isinstance(x, int) and abs(x) > 2**1023 for x in items)


CHEAP_LIMITS = {"n_side": 10, "solver_iterations": 100, "physics_hz": 1200.0, "settle_time": 1.0}


RATES = {  # values that make physics_hz / control_hz an integer often enough
    "physics_hz": [240.0, 480.0, 600.0, 1200.0, 2400.0, 4800.0],
    "control_hz": [1.0, 2.0, 5.0, 10.0, 20.0, 40.0, 60.0, 120.0, 240.0],
}


def _in_range_value(field: str, cheap: bool) -> st.SearchStrategy:
    low, high, _ = RANGES[field]
    if field in RATES:
        limit = CHEAP_LIMITS.get(field, high) if cheap else high
        return st.sampled_from([v for v in RATES[field] if low <= v <= limit])
    if cheap and field in CHEAP_LIMITS:
        high = min(high, CHEAP_LIMITS[field])
    if isinstance(DEFAULTS[field], int):
        return st.integers(int(math.ceil(low)), int(high))
    if low > 0 and high / low > 100:
        return st.floats(math.log10(low), math.log10(high)).map(lambda e: min(max(10.0**e, low), high))
    return st.one_of(st.floats(low, high), st.sampled_from([low, high]))


@settings(max_examples=300, deadline=None)
@given(changes=config_changes(in_range=False))
def test_fuzz_config_validation_names_the_field(changes):
    try:
        config = ClothConfig(**changes)
    except ValueError as error:
        assert_clean(error, *changes)
        return
    hash(config)  # a valid config is a usable cache key
    for field in ClothConfig.field_names():
        value = getattr(config, field)
        if isinstance(value, float):
            assert math.isfinite(value), field


@pytest.mark.parametrize(
    ("field", "value"),
    [("n_side", 10**400), ("mass", 10**400), ("physics_hz", -(10**400)), ("initial_ee_position", (10**400, 0.0, 0.0))],
)
def test_config_integers_beyond_float_range(field, value):
    with pytest.raises(ValueError, match=field):
        ClothConfig(**{field: value})


# ----------------------------------------------------------------------------- ClothConfig: simulation in a subprocess
WORKER = r"""
import json, sys, time
import numpy as np
from cloth_gym.sim import ClothConfig, ClothSim
for line in sys.stdin:
    job = json.loads(line)
    fields = job["fields"]
    if "initial_ee_position" in fields:
        fields["initial_ee_position"] = tuple(fields["initial_ee_position"])
    start = time.perf_counter()
    try:
        sim = ClothSim(ClothConfig(**fields))
        try:
            rng = np.random.default_rng(job["seed"])
            for _ in range(job["steps"]):
                mesh = sim.step(np.array([0.0, *rng.uniform(-0.1, 0.1, 2)]))
                if sim.unstable:
                    break
            outcome = {"outcome": "unstable" if sim.unstable else "ok", "finite": bool(np.isfinite(mesh).all())}
        finally:
            sim.close()
    except Exception as error:
        outcome = {"outcome": "error", "type": type(error).__name__, "message": str(error)}
    outcome["seconds"] = time.perf_counter() - start
    print("RESULT " + json.dumps(outcome), flush=True)
"""


class SimWorker:
    """A persistent subprocess running ClothSim jobs; restarted after a crash or a hang."""

    def __init__(self) -> None:
        self.process: subprocess.Popen | None = None

    def _start(self) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-c", WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, text=True, bufsize=1,
        )
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._pump, args=(self.process, self.lines), daemon=True).start()

    @staticmethod
    def _pump(process: subprocess.Popen, lines: queue.Queue) -> None:
        for line in process.stdout:
            lines.put(line)
        lines.put(None)  # EOF: the worker died

    def run(self, fields: dict[str, Any], steps: int, timeout: float) -> dict[str, Any]:
        if self.process is None or self.process.poll() is not None:
            self._start()
        self.process.stdin.write(json.dumps({"fields": fields, "steps": steps, "seed": 0}) + "\n")
        self.process.stdin.flush()
        deadline = time.monotonic() + timeout + 30.0  # + interpreter start-up on the first job
        while True:  # PyBullet prints to stdout too: skip all but the result line
            try:
                line = self.lines.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                self.close()
                return {"outcome": "hang", "seconds": timeout}
            if line is None:
                code = self.process.wait()
                self.process = None
                return {"outcome": "crash", "returncode": code}
            if line.startswith("RESULT "):
                return json.loads(line.removeprefix("RESULT "))

    def close(self) -> None:
        if self.process is not None:
            self.process.kill()
            self.process.wait()
            self.process = None


@pytest.fixture(scope="module")
def sim_worker():
    worker = SimWorker()
    yield worker
    worker.close()


def _check_simulated_config(worker: SimWorker, changes: dict[str, Any], timeout: float) -> None:
    try:
        ClothConfig(**changes)
    except ValueError as error:
        assert_clean(error, *changes)
        return
    result = worker.run(changes, steps=20, timeout=timeout)
    assert result["outcome"] in ("ok", "unstable"), f"validated config {changes}: {result}"
    assert result["finite"], f"validated config {changes} returned a non-finite mesh: {result}"


@settings(max_examples=3, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(changes=config_changes(in_range=True, cheap=True))
def test_fuzz_validated_configs_simulate_in_a_subprocess(sim_worker, changes):
    _check_simulated_config(sim_worker, changes, timeout=60.0)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(changes=config_changes(in_range=True))
def test_fuzz_validated_configs_simulate_in_a_subprocess_long(sim_worker, changes):
    _check_simulated_config(sim_worker, changes, timeout=300.0)
