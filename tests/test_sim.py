"""Tests of the simulator core ``cloth_gym.sim`` (no Gymnasium involved)."""

from __future__ import annotations

import dataclasses
import glob
import os
import tempfile

import numpy as np
import pybullet as p
import pytest

from cloth_gym.controls import oscillation_controls, sample_oscillation_params
from cloth_gym.sim import ClothConfig, ClothSim, edge_strain, grid_positions, held_nodes, structural_edges
from cloth_gym.sim.mesh import grid_triangles, match_nodes

# Tolerances, from the strain measured at the defaults over 12 oscillation-law trajectories
# (R = 30…120°, A = 0.1 m per step): max 8.3 % (the jolt of the first 0.1 m step on the
# corner link), 99th percentile ≤ 1.7 %, mean |strain| ≤ 0.15 %. Margins ≈ 2×.
MAX_STRAIN = 0.15
P99_STRAIN = 0.03
MEAN_STRAIN = 0.005
# Node speeds 5 s after the hands stop were ≤ 0.012 m/s (peaks while moving: 2–4 m/s).
REST_SPEED = 0.03  # m/s
CORNER_TRACKING = 1e-3  # m (issue requirement)


def oscillation_deltas(range_deg: float, seed: int, n_steps: int = 100) -> np.ndarray:
    """(ΔX, ΔY, ΔZ) [n_steps, 3] from the paper's oscillation law, A = 0.1 m per step."""
    params = sample_oscillation_params(np.random.default_rng(seed), range_deg)
    controls = oscillation_controls(params, n_steps)
    return np.concatenate([np.zeros((n_steps, 1)), controls], axis=1)


@pytest.fixture(scope="module")
def sim():
    cloth = ClothSim()
    yield cloth
    cloth.close()


# ---------------------------------------------------------------------- geometry / order
def test_grid_order_and_topology():
    grid = grid_positions(8, 1.0)
    assert grid.shape == (64, 3)
    rows, cols = np.divmod(np.arange(64), 8)
    np.testing.assert_allclose(grid[:, 0], -0.5 + cols / 7)
    np.testing.assert_allclose(grid[:, 2], -1.0 + rows / 7)
    assert held_nodes(8) == (56, 63)
    assert len(grid_triangles(8)) == 2 * 49
    assert len(structural_edges(8)) == 2 * 8 * 7


def test_match_nodes_recovers_any_engine_order():
    expected = grid_positions(5, 1.0)
    shuffle = np.random.default_rng(0).permutation(len(expected))
    engine_order = expected[shuffle] + 1e-6  # as if the engine renumbered and rounded the nodes
    perm = match_nodes(engine_order, expected, tolerance=1e-4)
    np.testing.assert_allclose(engine_order[perm], expected, atol=1e-5)
    with pytest.raises(RuntimeError, match="cannot map"):
        match_nodes(engine_order + 0.05, expected, tolerance=1e-4)


def test_reset_mesh_follows_documented_layout(sim):
    mesh = sim.reset()
    assert mesh.shape == (64, 3) and mesh.dtype == np.float64
    assert sim.n_nodes == 64 and sim.held_nodes == (56, 63)
    np.testing.assert_array_equal(mesh, sim.rest_mesh)
    top = np.asarray(sim.config.initial_ee_position)
    np.testing.assert_allclose(sim.ee_position, top)
    np.testing.assert_allclose(mesh[[56, 63]], sim.ee_positions, atol=1e-9)
    np.testing.assert_allclose(sim.ee_positions, top + [[-0.5, 0, 0], [0.5, 0, 0]])
    # Every node sits near its grid place: column along +X, row counted up from the free edge.
    expected = grid_positions(8, 1.0) + top
    assert np.abs(mesh - expected)[:, [0, 2]].max() < 0.03  # gravity sag of a few mm..cm
    assert np.abs(mesh[:, 1] - top[1]).max() < 0.05  # a gentle bow out of the X–Z plane
    assert np.all(np.diff(mesh.reshape(8, 8, 3)[:, :, 0], axis=1) > 0.1)  # columns along +X
    assert np.all(np.diff(mesh.reshape(8, 8, 3)[:, :, 2], axis=0) > 0.1)  # rows upwards
    bottom_to_top = mesh[:8, 2].mean() - mesh[56:, 2].mean()
    assert -1.03 < bottom_to_top < -0.98  # hangs its full length, no visible stretch
    assert sim.time == 0.0 and not sim.unstable


def test_small_cloth_uses_its_own_layout():
    config = ClothConfig(n_side=4, side_length=0.6, initial_ee_position=(0.2, -0.1, 2.0))
    with ClothSim(config) as small:
        assert small.held_nodes == (12, 15) and small.n_nodes == 16
        mesh = small.mesh
        np.testing.assert_allclose(mesh[[12, 15]], [[-0.1, -0.1, 2.0], [0.5, -0.1, 2.0]], atol=1e-9)
        assert np.abs(mesh - (grid_positions(4, 0.6) + [0.2, -0.1, 2.0]))[:, [0, 2]].max() < 0.03


# ---------------------------------------------------------------------- physics
def test_initial_configuration_is_at_rest(sim):
    start = sim.reset()
    for _ in range(20):  # 1 s with the hands still
        mesh = sim.step(np.zeros(3))
    assert np.abs(mesh - start).max() < 1e-3
    assert sim.time == pytest.approx(1.0)


def test_corners_track_end_effectors(sim):
    deltas = oscillation_deltas(120, seed=3)
    sim.reset()
    start = sim.ee_position
    worst = 0.0
    for delta in deltas:
        mesh = sim.step(delta)
        worst = max(worst, np.linalg.norm(mesh[[56, 63]] - sim.ee_positions, axis=1).max())
    assert worst < CORNER_TRACKING
    np.testing.assert_allclose(sim.ee_position, start + deltas.sum(axis=0), atol=1e-12)
    np.testing.assert_allclose(sim.ee_positions[1] - sim.ee_positions[0], [1.0, 0.0, 0.0], atol=1e-12)
    # The regime of the authors' data: the held edge travels on the order of a meter.
    assert np.ptp(np.cumsum(deltas[:, 1])) > 0.8


@pytest.mark.parametrize("range_deg,seed", [(30, 0), (120, 1)])
def test_edges_stay_near_rest_length(sim, range_deg, seed):
    sim.reset()
    meshes = np.array([sim.step(delta) for delta in oscillation_deltas(range_deg, seed)])
    strain = np.abs(edge_strain(meshes, 8, 1.0))
    assert strain.max() < MAX_STRAIN
    assert np.quantile(strain, 0.99) < P99_STRAIN
    assert strain.mean() < MEAN_STRAIN
    # ...and it really moved: the free edge swings, it does not just hang.
    assert np.ptp(meshes[:, :8, 1].mean(axis=1)) > 0.5


def test_cloth_comes_to_rest_and_wakes_up(sim):
    sim.reset()
    for delta in oscillation_deltas(90, seed=5):
        sim.step(delta)
    previous = sim.mesh
    for _ in range(100):  # 5 s of stillness
        mesh = sim.step(np.zeros(3))
        speed = np.linalg.norm(mesh - previous, axis=1).max() * sim.config.control_hz
        previous = mesh
    assert speed < REST_SPEED
    # Sleeping is disabled: a resting cloth still follows the hands at once.
    sim.step(np.array([0.0, 0.05, 0.0]))
    for _ in range(5):
        moved = sim.step(np.zeros(3))
    free = np.setdiff1d(np.arange(64), sim.held_nodes)
    assert np.mean(moved[free, 1] - mesh[free, 1]) > 0.02


def test_same_actions_give_identical_meshes_across_instances():
    deltas = oscillation_deltas(60, seed=7, n_steps=30)
    first, second = ClothSim(), ClothSim()
    try:
        run_a = np.array([first.step(d) for d in deltas])
        run_b = np.array([second.step(d) for d in deltas])
        first.reset()
        run_c = np.array([first.step(d) for d in deltas])
    finally:
        first.close()
        second.close()
    np.testing.assert_array_equal(run_a, run_b)
    np.testing.assert_array_equal(run_a, run_c)


# ---------------------------------------------------------------------- faults
def test_instability_is_detected_and_never_returns_nan(sim):
    # Every validated config is simulable; a 20 m jump of the hands in one 0.05 s step
    # (400 m/s) leaves the cloth behind.
    before = sim.reset()
    after = sim.step(np.array([0.0, 20.0, 0.0]))
    assert sim.unstable and "side lengths" in sim.unstable_reason
    assert np.isfinite(after).all() and np.isfinite(sim.mesh).all()
    np.testing.assert_array_equal(after, before)  # the last sound mesh
    with pytest.raises(RuntimeError, match="unstable"):
        sim.step(np.zeros(3))
    sim.reset()
    assert not sim.unstable and sim.time == 0.0


@pytest.mark.parametrize("config", [
    dict(elastic_stiffness=1e4), dict(mass=0.1), dict(n_side=10), dict(bending_stiffness=1000.0),
    dict(physics_hz=240.0, air_drag=0.0), dict(damping_stiffness=100.0), dict(control_hz=1.0, n_side=16),
])
def test_unsimulable_combinations_are_refused_naming_the_fields(config):
    # Each field in range, the combination not (explicit springs diverge, or an env step takes seconds).
    with pytest.raises(ValueError, match="physics_hz"):
        ClothConfig(**config)


def test_stiffness_limit_is_just_below_the_measured_divergence():
    # (elastic + bending)·dt²/m_n: 0.593 ran 100 random steps at the action bound, 0.622 diverged.
    assert ClothConfig().stiffness_number == pytest.approx(0.415, abs=1e-3)
    assert ClothConfig(elastic_stiffness=720.0).stiffness_number < 0.55  # validates
    with pytest.raises(ValueError, match="elastic_stiffness"):
        ClothConfig(elastic_stiffness=740.0)


def test_unsimulable_config_fails_while_settling_and_cleans_up(monkeypatch):
    import cloth_gym.sim.config as config_module

    # Bypass validation (an unsimulable config no longer validates) to check the settle guard.
    monkeypatch.setattr(config_module, "MAX_STIFFNESS_NUMBER", float("inf"))
    pattern = os.path.join(tempfile.gettempdir(), "cloth_sim_*")
    temp_dirs = len(glob.glob(pattern))
    with pytest.raises(RuntimeError, match="settling"):
        ClothSim(ClothConfig(physics_hz=240.0, elastic_stiffness=1e4, settle_time=1.0, air_drag=0.0))
    assert len(glob.glob(pattern)) == temp_dirs


@pytest.mark.parametrize("delta", [np.zeros(2), np.zeros((1, 3)), [0.0, np.nan, 0.0], [0.0, 0.0, np.inf], "up"])
def test_bad_delta_is_rejected(sim, delta):
    sim.reset()
    with pytest.raises(ValueError, match="delta"):
        sim.step(delta)


@pytest.mark.parametrize(
    "field,value",
    [
        ("n_side", 1), ("n_side", 8.0), ("n_side", True), ("side_length", 0.0),
        ("mass", -0.3), ("mass", 0.0), ("mass", float("nan")), ("mass", "heavy"),
        ("elastic_stiffness", 0.0), ("damping_stiffness", -1.0), ("bending_stiffness", -5.0),
        ("friction", -0.1), ("collision_margin", 0.0), ("physics_hz", 120.0), ("physics_hz", 250.0),
        ("control_hz", 0.0), ("solver_iterations", 0), ("gravity", -9.81),
        ("damping_all_directions", 1), ("use_self_collision", "no"),
        ("initial_ee_position", (0.0, 0.0)), ("initial_ee_position", (0.0, float("nan"), 1.0)),
        ("settle_time", -1.0), ("settle_tolerance", 0.0), ("instability_distance", 1.0),
        # documented ranges: values that crashed, hung or froze PyBullet
        ("mass", 1e300), ("mass", 1e-9), ("n_side", 1000), ("physics_hz", 1e9), ("solver_iterations", 10**9),
        ("elastic_stiffness", 1e12), ("settle_time", 1e9), ("n_side", 10**400), ("mass", 10**400), ("control_hz", 1e-6), ("gravity", 1e6),
        ("initial_ee_position", (0.0, 0.0, 1e12)), ("initial_bow", 0.9), ("side_length", 1e6),
        # air drag
        ("air_drag", -1.0), ("air_drag", float("nan")), ("air_drag", "strong"), ("drag_nodes", "some"),
        ("physics_hz", 480.0), ("air_drag", 99.0),
    ],
)
def test_bad_config_value_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ClothConfig(**{field: value})


def test_config_is_hashable_and_derives_substeps():
    config = ClothConfig(initial_ee_position=[0, 0, 1])  # a list is stored as a tuple
    assert config.initial_ee_position == (0.0, 0.0, 1.0)
    assert hash(config) == hash(dataclasses.replace(config))
    assert ClothConfig(physics_hz=240.0, control_hz=20.0, air_drag=0.0, elastic_stiffness=80.0, bending_stiffness=40.0).substeps == 12
    assert ClothConfig().substeps * ClothConfig().control_dt == pytest.approx(1 / 20 * ClothConfig().substeps)
    with pytest.raises(TypeError, match="ClothConfig"):
        ClothSim({"mass": 0.3})


def test_close_is_idempotent_and_final():
    cloth = ClothSim()
    cloth.close()
    cloth.close()
    assert cloth.closed
    with pytest.raises(RuntimeError, match="closed"):
        cloth.step(np.zeros(3))


def test_render_returns_rgb_image_showing_the_cloth(sim):
    sim.reset()
    image = sim.render(width=96, height=72)
    assert image.shape == (72, 96, 3) and image.dtype == np.uint8
    background = image[0, 0]
    covered = np.any(image != background, axis=2).mean()
    assert 0.01 < covered < 0.9  # the cloth occupies part of the frame
    sim.step(np.array([0.0, 0.1, 0.0]))
    assert not np.array_equal(sim.render(width=96, height=72), image)
    with pytest.raises(ValueError, match="width"):
        sim.render(width=0)


# ---------------------------------------------------------------------- resources
def _rss_kib() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


@pytest.mark.slow
def test_thousand_create_step_close_cycles_leak_nothing():
    def cycle() -> ClothSim:
        cloth = ClothSim()
        cloth.step(np.array([0.0, 0.05, 0.0]))
        cloth.close()
        return cloth

    for _ in range(50):  # warm-up: caches, allocator pools
        cycle()
    temp_dirs = len(glob.glob(os.path.join(tempfile.gettempdir(), "cloth_sim_*")))
    rss_before = _rss_kib()
    client_ids = []
    for _ in range(1000):
        cloth = cycle()
        client_ids.append(cloth.client_id)
    growth_mib = (_rss_kib() - rss_before) / 1024
    assert growth_mib < 8, f"RSS grew by {growth_mib:.1f} MiB over 1000 cycles"
    assert max(client_ids) < 16, "physics client slots are not being freed"
    assert all(p.getConnectionInfo(physicsClientId=i)["isConnected"] == 0 for i in set(client_ids))
    assert len(glob.glob(os.path.join(tempfile.gettempdir(), "cloth_sim_*"))) == temp_dirs



# ---------------------------------------------------------------------- air drag
# The pre-drag cloth (spring damping 0.012 N·s/m, no drag) as the code before air drag
# produced it: nodes 0, 7, 27 of the rest mesh and after 40 oscillation-law steps (R = 90°,
# oscillation seed 3). PyBullet is deterministic: the tolerance only allows for summation
# order differences on another CPU.
UNDAMPED_REST = [[-0.499578081911, 0.000909883475, 0.498032636666],
                 [0.500361327355, 0.001232973955, 0.498244956145],
                 [-0.071152046252, 0.002016458135, 0.926796748442]]
UNDAMPED_AFTER_40 = [[-0.499227570653, -0.887859841834, 0.361819690962],
                     [0.499916296848, -0.891107835423, 0.361888237776],
                     [-0.070972679519, -0.83533856323, 0.78700831172]]
UNDAMPED = dict(air_drag=0.0, damping_stiffness=0.012)
# Energy decay rates measured after a 0.3 m push (see energy_decay_rate): 4.45 s⁻¹ at 600 Hz,
# 4.54 s⁻¹ at 1200 Hz (+1.9 %), 0.80 s⁻¹ without drag (the same spring damping).
RATE_TOLERANCE = 0.05  # relative: "the same response within a few %"


def test_zero_drag_reproduces_the_undamped_cloth():
    deltas = oscillation_deltas(90, seed=3, n_steps=40)
    with ClothSim(ClothConfig(**UNDAMPED)) as cloth:
        assert cloth.bullet_handles.client.getNumBodies() == 3  # cloth and the two hands, no proxies
        np.testing.assert_allclose(cloth.rest_mesh[[0, 7, 27]], UNDAMPED_REST, atol=1e-9)
        for delta in deltas:
            mesh = cloth.step(delta)
    np.testing.assert_allclose(mesh[[0, 7, 27]], UNDAMPED_AFTER_40, atol=1e-9)


def test_drag_proxies_follow_the_config():
    config = ClothConfig()
    assert len(config.drag_node_indices) == 31 and set(config.drag_node_indices).isdisjoint(held_nodes(8))
    assert len(ClothConfig(drag_nodes="all").drag_node_indices) == 62
    # c = m_p·m_n / ((m_n + m_p)·dt) recovers the lumped coefficient on each proxy node
    m_n, m_p, dt = config.node_mass, config.proxy_mass, config.physics_dt
    lumped = config.drag_coefficient * 62 / 31
    assert m_p * m_n / ((m_n + m_p) * dt) == pytest.approx(lumped, rel=1e-12)
    assert config.drag_coefficient == pytest.approx(config.air_drag * config.mass / 64)
    # the proxy mass follows the physics rate so that the drag does not
    assert ClothConfig(physics_hz=1200.0).proxy_mass < 0.51 * m_p
    with ClothSim(config) as cloth:
        assert cloth.bullet_handles.client.getNumBodies() == 3 + 31


def energy_decay_rate(config: ClothConfig) -> float:
    """Decay rate (s⁻¹) of the cloth's mechanical energy after a 0.3 m push of the hands in Y,
    fitted over 0.2–1.2 s after the hands stop (velocities by finite differences at 20 Hz)."""
    with ClothSim(config) as cloth:
        for _ in range(3):
            cloth.step(np.array([0.0, 0.1, 0.0]))
        meshes = np.array([cloth.mesh] + [cloth.step(np.zeros(3)) for _ in range(25)])
        rest = cloth.rest_mesh + np.array([0.0, 0.3, 0.0])
    velocity = np.diff(meshes, axis=0) * config.control_hz
    height = 0.5 * (meshes[1:, :, 2] + meshes[:-1, :, 2]) - rest[:, 2]
    energy = config.node_mass * (0.5 * (velocity ** 2).sum(axis=(1, 2)) + config.gravity * height.sum(axis=1))
    t = (np.arange(len(energy)) + 0.5) / config.control_hz
    window = (t > 0.2) & (t < 1.2)
    return float(-np.polyfit(t[window], np.log(energy[window]), 1)[0])


def test_drag_damps_a_released_cloth_at_the_same_rate_at_two_physics_rates():
    with_drag = energy_decay_rate(ClothConfig())
    without = energy_decay_rate(ClothConfig(air_drag=0.0))
    assert with_drag > 3.0 and without < with_drag / 3  # measured 4.45 vs 0.80 s⁻¹
    assert energy_decay_rate(ClothConfig(physics_hz=1200.0)) == pytest.approx(with_drag, rel=RATE_TOLERANCE)


def test_rest_cache_is_keyed_on_the_drag_configuration():
    configs = [ClothConfig(), ClothConfig(**UNDAMPED), ClothConfig(drag_nodes="all")]
    rests = []
    for config in configs:
        with ClothSim(config) as cloth:
            rests.append(cloth.rest_mesh)
            assert config in ClothSim._rest_cache
    # The proxies' small weight sags the cloth a little: every drag configuration settles anew.
    assert np.abs(rests[0] - rests[1]).max() > 1e-6
    assert np.abs(rests[0] - rests[2]).max() > 1e-6


def test_a_cloth_that_lets_go_of_its_hands_is_flagged(sim):
    sim.reset()
    client, cloth_id, hands = sim.bullet_handles
    for anchor in range(2):  # PyBullet numbers the two hand anchors first
        client.removeConstraint(anchor)
    for _ in range(30):
        sim.step(np.array([0.0, 0.1, 0.0]))
        if sim.unstable:
            break
    assert sim.unstable and "end-effector" in sim.unstable_reason
    assert np.isfinite(sim.mesh).all()
    sim.reset()
    assert not sim.unstable and sim.unstable_reason is None


def test_copying_or_pickling_a_sim_is_refused_and_the_original_survives(sim):
    import copy
    import pickle

    sim.reset()
    for attempt in (copy.deepcopy, copy.copy, pickle.dumps):
        with pytest.raises(TypeError, match="ClothSim"):
            attempt(sim)
    assert np.isfinite(sim.step(np.array([0.0, 0.05, 0.0]))).all()


# ---------------------------------------------------------------------- alternating drag proxies
# The default drag-damped cloth as the code before drag_nodes="alternating" produced it (nodes 0,
# 7, 27 of the rest mesh and after 40 oscillation-law steps, R = 90°, oscillation seed 3).
DEFAULT_REST = [[-0.499587471766, 0.001366581873, 0.498002561621],
                [0.500352559524, 0.001439227476, 0.498205585811],
                [-0.071156010558, 0.002012986445, 0.926764752831]]
DEFAULT_AFTER_40 = [[-0.499942883115, 0.24441659369, 0.859784856956],
                    [0.498516945766, 0.220126451253, 0.82310343725],
                    [-0.071581726503, -0.122003961869, 1.081541145069]]
ALTERNATING = dict(drag_nodes="alternating", damping_stiffness=0.0)


def test_default_drag_cloth_is_unchanged_by_the_alternating_option():
    config = ClothConfig()
    assert config.drag_swap_steps == 0 and config.drag_node_sets == (config.drag_node_indices,)
    assert config.proxy_masses == (config.proxy_mass,)
    with ClothSim(config) as cloth:
        np.testing.assert_allclose(cloth.rest_mesh[[0, 7, 27]], DEFAULT_REST, atol=1e-9)
        for delta in oscillation_deltas(90, seed=3, n_steps=40):
            mesh = cloth.step(delta)
    np.testing.assert_allclose(mesh[[0, 7, 27]], DEFAULT_AFTER_40, atol=1e-9)


@pytest.mark.parametrize("n_side", [8, 7])
def test_alternating_sets_cover_the_free_nodes_and_carry_the_configured_drag(n_side):
    config = ClothConfig(n_side=n_side, **ALTERNATING)
    even, odd = config.drag_node_sets
    free = set(range(config.n_nodes)) - set(held_nodes(n_side))
    assert set(even) | set(odd) == free and not set(even) & set(odd)
    assert config.drag_node_indices == even == ClothConfig(n_side=n_side).drag_node_indices
    m_n, dt = config.node_mass, config.physics_dt
    for nodes, m_p in zip(config.drag_node_sets, config.proxy_masses):
        # each set's proxies together carry the drag of every free node
        total = len(nodes) * m_p * m_n / ((m_n + m_p) * dt)
        assert total == pytest.approx(config.drag_coefficient * len(free), rel=1e-12)
    assert config.proxy_mass == config.proxy_masses[0]
    assert config.drag_fraction == pytest.approx(max(
        m_p / (m_n + m_p) for m_p in config.proxy_masses), rel=1e-12)
    assert config.drag_swap_steps == 60  # 0.1 s at 600 Hz
    assert ClothConfig(physics_hz=1200.0, **ALTERNATING).drag_swap_steps == 120
    assert ClothConfig(air_drag=0.0, drag_nodes="alternating").drag_node_sets == ()


def test_bad_drag_layout_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="drag_nodes must be one of .*alternating"):
        ClothConfig(drag_nodes="alternate")
    with pytest.raises(ValueError, match="air_drag=80.0 .*at most 25 %"):  # 27 % of the velocity per step
        ClothConfig(drag_nodes="alternating", air_drag=80.0)


@pytest.mark.parametrize("n_side", [8, 7])
def test_alternating_proxies_move_to_the_other_sublattice_every_tenth_of_a_second(n_side):
    config = ClothConfig(n_side=n_side, **ALTERNATING)
    with ClothSim(config) as cloth:
        client = cloth.bullet_handles.client

        def proxy_positions() -> np.ndarray:
            return np.array([client.getBasePositionAndOrientation(body)[0]
                             for body in range(3, client.getNumBodies())])

        for steps, nodes in ((1, 0), (2, 1), (3, 1), (4, 0)):  # 2 control steps = 0.1 s per set
            mesh = cloth.step(np.array([0.0, 0.02, 0.0]))
            assert client.getNumBodies() == 3 + len(config.drag_node_sets[nodes]), steps
            if steps % 2 == 0:  # just moved: every proxy sits on a node of the new set
                np.testing.assert_allclose(proxy_positions(), mesh[list(config.drag_node_sets[nodes])],
                                           atol=1e-6)
        # a reset starts from the first set again
        cloth.reset()
        assert client.getNumBodies() == 3 + len(config.drag_node_sets[0])


def test_alternating_drag_settles_without_spring_damping():
    """The checkerboard without spring damping keeps ringing (its other sublattice has no
    drag); moving the proxies between the sublattices damps every node."""
    speeds = {}
    for label, config in (("checkerboard", ClothConfig(damping_stiffness=0.0)),
                          ("alternating", ClothConfig(**ALTERNATING))):
        with ClothSim(config) as cloth:
            for delta in oscillation_deltas(120, seed=1, n_steps=40):
                cloth.step(delta)
            meshes = [cloth.step(np.zeros(3)) for _ in range(61)]
        speeds[label] = np.linalg.norm(meshes[-1] - meshes[-2], axis=1).max() * config.control_hz
    assert speeds["alternating"] < 0.01 < 0.03 < speeds["checkerboard"], speeds
