"""The SUMO merge env end to end: gymnasium contract, built scenarios, determinism, bad input."""

import copy
import gc
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pabal.env
from pabal.env import ENV_ID, OnRampMergeEnv, SumoError
from pabal.env.network import RoadGeometry

pytestmark = pytest.mark.sumo
G = RoadGeometry()
EMPTY = (0.0, 0.0, 0.0)


@pytest.fixture
def env():
    e = OnRampMergeEnv()
    yield e
    e.close()


@pytest.fixture
def empty_road():
    e = OnRampMergeEnv(lane_rates=EMPTY)
    yield e
    e.close()


def run(e, actions):
    for a in actions:
        obs, reward, terminated, truncated, info = e.step(np.asarray(a, dtype=np.float32))
        if terminated or truncated:
            return obs, reward, terminated, truncated, info
    return obs, reward, terminated, truncated, info


def test_import_does_not_load_sumo():
    code = (
        "import sys, pabal.env; assert 'libsumo' not in sys.modules and 'traci' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_registered_and_check_env():
    assert ENV_ID in gym.registry
    e = gym.make(ENV_ID, density="sparse")
    try:
        check_env(e.unwrapped, skip_render_check=True)
    finally:
        e.close()


def test_spaces(env):
    assert env.observation_space.shape == (57,) and env.observation_space.dtype == np.float32
    paper = OnRampMergeEnv(reading="paper")
    assert paper.observation_space.shape == (56,)
    paper.close()
    assert env.action_space.low.tolist() == pytest.approx([-3.0, -0.7])
    assert env.action_space.high.tolist() == pytest.approx([3.0, 0.7])


def test_rollout_stays_in_bounds_and_reports(env):
    obs, info = env.reset(seed=3)
    rng = np.random.default_rng(0)
    outcomes = set()
    for _ in range(400):
        assert env.observation_space.contains(obs)
        action = [rng.uniform(-3, 3), rng.uniform(-0.05, 0.05)]
        obs, reward, terminated, truncated, info = env.step(action)
        assert np.isfinite(reward)
        assert reward == pytest.approx(sum(info["reward_terms"].values()))
        assert set(info) >= {"outcome", "is_success", "distance", "reward_terms", "ego_state"}
        if terminated or truncated:
            outcomes.add(info["outcome"])
            assert info["outcome"] != "running"
            obs, info = env.reset()
            assert info["distance"] == 0.0 and info["outcome"] == "running"
    assert outcomes


def test_initial_state_is_on_the_ramp(env):
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        _x, _y, phi, v = info["ego_state"]
        assert info["lane"] == 0 and 10.0 <= v <= 20.0
        assert abs(phi - G.ramp_angle) <= 0.05 + 1e-9
        assert obs[7] > 0.0  # d_m: away from the mainline


def trajectory(e, seed, steps=60):
    obs, _ = e.reset(seed=seed)
    out = [obs]
    for k in range(steps):
        obs, reward, terminated, truncated, _ = e.step([np.sin(k / 5.0), 0.01 * np.cos(k / 7.0)])
        out.append(np.append(obs, reward))
        if terminated or truncated:
            obs, _ = e.reset()
            out.append(obs)
    return out


def test_seed_makes_episodes_reproducible(env):
    a = trajectory(env, 11)
    b = trajectory(env, 11)
    c = trajectory(env, 12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=False))


def test_libsumo_and_traci_agree(env):
    other = OnRampMergeEnv(backend="traci")
    try:
        a, b = trajectory(env, 5, 30), trajectory(other, 5, 30)
        assert all(np.allclose(x, y) for x, y in zip(a, b, strict=True))
    finally:
        other.close()


def test_second_libsumo_env_is_a_clear_error(env):
    env.reset(seed=0)
    second = OnRampMergeEnv()
    with pytest.raises(SumoError, match="one simulation per process"):
        second.reset(seed=0)
    second.close()
    env.close()
    third = OnRampMergeEnv()
    third.reset(seed=0)
    third.step([0.0, 0.0])
    del third  # dropped without close(): its simulation is reclaimed by the next env
    gc.collect()
    fourth = OnRampMergeEnv()
    fourth.reset(seed=0)
    fourth.close()


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [-np.inf, 0.0]])
def test_non_finite_action_is_a_value_error(env, bad):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(bad)


def test_wrong_action_shape(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step([0.0, 0.0, 0.0])


def test_out_of_range_action_is_clipped(env):
    env.reset(seed=4)
    clipped = env.step([10.0, 5.0])
    env.reset(seed=4)
    limit = env.step([3.0, 0.7])
    assert np.array_equal(clipped[0], limit[0]) and clipped[1] == limit[1]


def test_step_after_the_end_needs_reset(empty_road):
    empty_road.reset(seed=0, options={"ego_state": [240.0, G.accel_center_y, 0.0, 20.0]})
    *_, terminated, _, _ = run(empty_road, [[0.0, 0.0]] * 20)
    assert terminated
    with pytest.raises(RuntimeError, match="reset"):
        empty_road.step([0.0, 0.0])


def test_success(empty_road):
    empty_road.reset(seed=0, options={"ego_state": [150.0, -12.5, 0.05, 20.0]})
    _obs, reward, terminated, truncated, info = run(empty_road, [[0.0, 0.0]] * 60)
    assert info["outcome"] == "success" and info["is_success"]
    assert terminated and not truncated and reward == 1000.0
    x, y, _phi, _ = info["ego_state"]
    assert y - 0.9 >= G.main_right_y - 0.3 and x < G.accel_end_x
    assert info["distance"] > 0


def test_no_success_with_a_steep_heading(empty_road):
    empty_road.reset(seed=0, options={"ego_state": [120.0, -12.5, 0.3, 10.0]})
    _, reward, _terminated, _, info = run(empty_road, [[0.0, 0.0]] * 80)
    assert info["outcome"] == "off_road" and reward == -1000.0  # crossed all lanes at 0.3 rad


def test_collision_with_a_placed_truck(empty_road):
    truck_x = 157.0
    empty_road.reset(
        seed=0,
        options={
            "ego_state": [150.0, -12.0, 0.4, 10.0],
            "vehicles": [("truck", 1, truck_x, 0.0)],
        },
    )
    others = empty_road.world().others
    assert len(others) == 1
    assert others[0, :2] == pytest.approx([truck_x, G.lane_center_y(1)], abs=0.5)
    _, reward, terminated, _, info = run(empty_road, [[0.0, 0.0]] * 30)
    assert info["outcome"] == "collision" and terminated and reward == -5000.0


def test_end_of_the_acceleration_lane(empty_road):
    empty_road.reset(seed=0, options={"ego_state": [230.0, G.accel_center_y, 0.0, 20.0]})
    _, reward, terminated, _, info = run(empty_road, [[0.0, 0.0]] * 30)
    assert info["outcome"] == "accel_lane_end" and terminated and reward == -1000.0
    assert info["ego_state"][0] + 2.4 >= G.accel_end_x


def test_off_road_from_the_ramp(empty_road):
    empty_road.reset(seed=0)
    _, _, terminated, _, info = run(empty_road, [[0.0, -0.7]] * 30)
    assert info["outcome"] == "off_road" and terminated


@pytest.mark.parametrize(
    ("reading", "truncation", "penalty"), [("task", False, -1000.0), ("paper", True, -200.0)]
)
def test_timeout_ends_the_episode_as_a_failure(reading, truncation, penalty):
    """The task reading ends the episode at the timeout (a terminal failure, no bootstrap); the
    paper's reading truncates it."""
    e = OnRampMergeEnv(lane_rates=EMPTY, reading=reading)
    try:
        e.reset(seed=0, options={"ego_state": [120.0, G.accel_center_y, 0.0, 0.0]})
        steps = 0
        while True:
            _, reward, terminated, truncated, info = e.step([-3.0, 0.0])
            steps += 1
            if terminated or truncated:
                break
    finally:
        e.close()
    assert steps == 300 and truncated == truncation and terminated != truncation
    assert info["outcome"] == "timeout" and reward == penalty


def test_safety_reward_flag():
    e = OnRampMergeEnv(safety_reward=False)
    try:
        e.reset(seed=1)
        for _ in range(5):
            *_, info = e.step([0.0, 0.0])
            assert info["reward_terms"]["safe"] == 0.0
    finally:
        e.close()


def test_world_matches_the_env(env):
    _obs, info = env.reset(seed=2)
    world = env.world()
    assert np.array_equal(world.ego_state, info["ego_state"])
    assert (world.ego_length, world.ego_width) == (4.8, 1.8)
    assert world.others.ndim == 2 and world.others.shape[1] == 6
    assert np.isfinite(world.others).all()
    assert world.left_edge.shape[1] == world.right_edge.shape[1] == 2
    assert world.params.dt == pytest.approx(0.1)
    speeds = world.others[:, 3]
    assert np.all(speeds >= 0.0) and np.all(world.others[:, 4] >= 4.0)


def test_traffic_density_presets():
    counts = {}
    for density in ("sparse", "dense"):
        e = OnRampMergeEnv(density=density)
        try:
            e.reset(seed=0)
            counts[density] = len(e.world().others)
        finally:
            e.close()
    assert counts["dense"] > counts["sparse"] > 0


def test_bad_configuration():
    with pytest.raises(ValueError, match="density"):
        OnRampMergeEnv(density="rush-hour")
    with pytest.raises(ValueError, match="lane_rates"):
        OnRampMergeEnv(lane_rates=(0.1, 0.2))
    with pytest.raises(ValueError, match="backend"):
        OnRampMergeEnv(backend="grpc")
    for rate in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="steer_rate"):
            OnRampMergeEnv(steer_rate=rate)


def test_sumo_failure_mid_episode_is_reported_and_reset_recovers(env):
    env.reset(seed=0)
    env._api.vehicle.remove("ego")
    with pytest.raises(SumoError, match="SUMO failed during step"):
        env.step([0.0, 0.0])
    obs, _info = env.reset()
    assert env.observation_space.contains(obs)
    env.step([0.0, 0.0])


def test_rgb_array_render():
    e = OnRampMergeEnv(render_mode="rgb_array")
    try:
        e.reset(seed=0)
        frame = e.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert frame.shape[1] == 1280
        ego = np.all(np.abs(frame.astype(int) - [140, 0, 191]) < 12, axis=-1)
        assert ego.sum() > 20
        grass = np.all(np.abs(frame.astype(int) - [140, 178, 115]) < 6, axis=-1)
        assert grass.mean() > 0.3  # the off-road area, which an axis-less figure would leave white
    finally:
        e.close()


def test_package_exports():
    assert set(pabal.env.DENSITY_PRESETS) == {"sparse", "medium", "dense"}
    assert len(pabal.env.FLEET) == 4


def test_reset_continues_the_running_traffic(env):
    env.reset(seed=6)
    for _ in range(3):
        env.step([0.0, 0.0])
    before = {tuple(row) for row in env.world().others}
    env.reset()
    after = {tuple(row) for row in env.world().others}
    assert before & after  # the same vehicles at the same places: no reload, no SUMO step


def test_the_traffic_is_fetched_from_sumo_once_per_step(env, monkeypatch):
    env.reset(seed=6)
    api = env._api.vehicle
    fetch = api.getContextSubscriptionResults
    calls = []
    counted = lambda *args: calls.append(args) or fetch(*args)  # noqa: E731
    monkeypatch.setattr(api, "getContextSubscriptionResults", counted)
    for _ in range(3):
        env.step([0.0, 0.0])
    env.reset()  # reads the last step's traffic again, around the ego's new place
    assert len(calls) == 3
    rows = env._rows
    env._results = None  # as a fresh fetch would see it
    assert env._read_traffic()[0] == rows and len(calls) == 4


def test_initial_states_draw_uniformly_from_the_ramp_box(env):
    from pabal.env.merge_env import _INIT_HIGH, _INIT_LOW

    env.reset(seed=3)
    twin = copy.deepcopy(env.np_random)
    for _ in range(20):
        along, offset, heading, speed = twin.uniform(_INIT_LOW, _INIT_HIGH).tolist()
        x, y = G.ramp_point(along, offset).tolist()
        assert env._initial_state().tolist() == [x, y, G.ramp_angle + heading, speed]


def test_close_then_reset_restarts(env):
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="reset"):
        env.step([0.0, 0.0])
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_bad_placed_vehicle(empty_road):
    with pytest.raises(ValueError, match="type must be one of"):
        empty_road.reset(seed=0, options={"vehicles": [("bus", 1, 150.0, 20.0)]})
    with pytest.raises(ValueError, match="finite"):
        empty_road.reset(seed=0, options={"ego_state": [np.nan, 0.0, 0.0, 0.0]})


def test_render_without_mode_returns_none(env):
    env.reset(seed=0)
    assert env.render() is None


def test_sumo_sees_the_ego_where_the_bicycle_model_put_it(empty_road):
    empty_road.reset(seed=0, options={"ego_state": [140.0, -12.0, 0.03, 18.0]})
    for _ in range(5):
        *_, info = empty_road.step([1.0, 0.01])
    x, y, phi, _ = info["ego_state"]
    front = np.array([x + 2.4 * np.cos(phi), y + 2.4 * np.sin(phi)])
    sumo = empty_road._api.vehicle
    assert np.allclose(sumo.getPosition("ego"), front, atol=1e-6)
    assert sumo.getAngle("ego") == pytest.approx(90.0 - np.degrees(phi), abs=1e-6)


@pytest.mark.parametrize(("resolution", "yields"), [(1.875, True), (None, False)])
def test_traffic_reacts_to_an_ego_overlapping_its_lane(resolution, yields):
    """A cooperative car behind an ego whose left side is 0.55 m into its lane brakes for it
    under the sublane model; with whole lanes it sees nothing until the ego's centre crosses."""
    e = OnRampMergeEnv(lane_rates=EMPTY, lateral_resolution=resolution)
    try:
        e.reset(
            seed=0,
            options={
                "ego_state": [130.0, -11.9, 0.0, 15.0],
                "vehicles": [("cooperative", 1, 100.0, 25.0)],
            },
        )
        for _ in range(30):
            e.step([0.0, 0.0])
        follower_speed = e.world().others[0, 3]
    finally:
        e.close()
    assert bool(follower_speed < 20.0) == yields


def test_human_mode_needs_a_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(SumoError, match="display"):
        OnRampMergeEnv(render_mode="human")


def test_one_env_per_process_in_a_vector_env():
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make(ENV_ID, density="sparse")] * 2)
    try:
        obs, _ = envs.reset(seed=[1, 2])
        assert obs.shape == (2, 57)
        for _ in range(5):
            obs, reward, *_ = envs.step(np.zeros((2, 2), dtype=np.float32))
        assert np.isfinite(reward).all() and not np.array_equal(obs[0], obs[1])
    finally:
        envs.close()


def test_distance_to_the_mainline_costs_only_from_the_junction(empty_road):
    """On the ramp r_task holds no d_m term (a pure time penalty there); past it, it does."""
    start = G.ramp_point(10.0)
    empty_road.reset(seed=0, options={"ego_state": [*start, G.ramp_angle, 10.0]})
    *_, info = empty_road.step([0.0, 0.0])
    assert info["reward_terms"]["task"] > -0.1  # on the centreline, aligned: d_m alone is -7
    empty_road.reset(seed=0, options={"ego_state": [120.0, G.accel_center_y, 0.0, 10.0]})
    *_, info = empty_road.step([0.0, 0.0])
    d_m = (G.main_right_y - G.accel_center_y) / G.lane_width
    assert info["reward_terms"]["task"] == pytest.approx(-(d_m**2), abs=0.05)


@pytest.mark.parametrize(("reading", "steps"), [("task", 5), ("paper", 1)])
def test_success_needs_a_settled_hold_in_the_task_reading(reading, steps):
    e = OnRampMergeEnv(lane_rates=EMPTY, reading=reading)
    try:
        e.reset(seed=0, options={"ego_state": [160.0, G.lane_center_y(1), 0.0, 20.0]})
        n, terminated = 0, False
        while not terminated and n < 10:
            *_, terminated, _, info = e.step([0.0, 0.0])
            n += 1
    finally:
        e.close()
    assert info["outcome"] == "success" and n == steps


def test_crossing_lanes_fast_is_no_success():
    """Inside the mainline at 0.09 rad and 25 m/s (2.2 m/s sideways): the paper's reading scores
    a success at once, the task reading waits for the ego to settle; it never does and leaves the
    road."""
    outcomes = {}
    for reading in ("task", "paper"):
        e = OnRampMergeEnv(lane_rates=EMPTY, reading=reading)
        try:
            e.reset(seed=0, options={"ego_state": [150.0, G.lane_center_y(1), 0.09, 25.0]})
            *_, info = run(e, [[0.0, 0.0]] * 40)
            outcomes[reading] = info["outcome"]
        finally:
            e.close()
    assert outcomes == {"task": "off_road", "paper": "success"}


def test_lane_end_distance_is_the_last_element(empty_road):
    obs, _ = empty_road.reset(seed=0, options={"ego_state": [150.0, G.accel_center_y, 0.0, 10.0]})
    assert obs[56] == pytest.approx((G.accel_end_x - 150.0) / 100.0)
    obs, *_ = empty_road.step([0.0, 0.0])
    assert obs[56] == pytest.approx((G.accel_end_x - 151.0) / 100.0, abs=1e-3)
    start, _ = empty_road.reset(seed=0)
    assert 1.8 < start[56] < 2.0  # on the ramp, about 190 m from the lane's end


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"density": "foo"}, "density must be one of"),
        ({"reward_weights": {"kc1": 1}}, "kc1"),
        ({"steer_rate": -0.4}, "steer_rate must be a finite number > 0"),
        ({"reward_weights": {"k_dsteer": -5.0}}, "k_dsteer .* needs steer_rate"),
        ({"steer_command": "rate"}, 'steer_command "rate" .* needs steer_rate'),
        ({"steer_command": "turn"}, "steer_command must be one of"),
        ({"exploring_starts": 2.0}, r"exploring_starts must be a share in \[0, 1\]"),
    ],
)
def test_env_kwargs_the_env_rejects_are_a_config_error(kwargs, message):
    from pabal import builder
    from pabal.config import ConfigError, EnvConfig

    with pytest.raises(ConfigError, match=f"env.kwargs: {ENV_ID} rejects them: .*{message}"):
        builder.make_env(EnvConfig(id=ENV_ID, kwargs=kwargs))


def test_a_steering_rate_limit_turns_the_wheels_a_step_at_a_time():
    """steer_rate 0.4 rad/s: 0.04 rad per 0.1 s step towards the command, the angle applied
    last at the end of the state, and the shield told what is within reach."""
    e = OnRampMergeEnv(lane_rates=EMPTY, steer_rate=0.4)
    try:
        assert e.observation_space.shape == (58,)
        obs, _ = e.reset(seed=0)
        assert obs[57] == 0.0
        applied = []
        for command in (0.7, 0.7, 0.0, -0.01):
            obs, *_ = e.step(np.array([0.0, command], np.float32))
            applied.append(float(obs[57]) * 0.7)
        assert applied == pytest.approx([0.04, 0.08, 0.04, 0.0], abs=1e-6)
        low, high = e.world().reachable
        assert low.tolist() == pytest.approx([-3.0, -0.04]) and high.tolist() == pytest.approx(
            [3.0, 0.04]
        )
    finally:
        e.close()


def test_the_wheel_angle_change_is_charged_per_step_of_the_limit():
    """k_dsteer charges (applied change / 0.04 rad)^2: a full step costs the weight, holding
    the angle nothing, and a command beyond reach only what is applied."""
    only_dsteer = {"k_dsteer": -5.0, "k_c1": 0.0, "k_c2": 0.0}
    e = OnRampMergeEnv(lane_rates=EMPTY, steer_rate=0.4, reward_weights=only_dsteer)
    try:
        e.reset(seed=0, options={"ego_state": [150.0, G.accel_center_y, 0.0, 10.0]})
        comforts = []
        for command in (0.7, 0.06, 0.06):  # applied changes: +0.04, +0.02, 0
            *_, info = e.step(np.array([0.0, command], np.float32))
            comforts.append(info["reward_terms"]["comfort"])
        assert comforts == pytest.approx([-5.0, -5.0 * 0.25, 0.0], abs=1e-6)
    finally:
        e.close()


def test_a_rate_command_turns_the_wheels_by_its_share_of_a_step():
    """steer_command "rate": +-0.7 turns a full step of the limit, 0 holds the wheel, and
    `controls` / `command` translate between the action and the wheel angle it leads to."""
    e = OnRampMergeEnv(lane_rates=EMPTY, steer_rate=0.4, steer_command="rate")
    try:
        e.reset(seed=0, options={"ego_state": [150.0, G.accel_center_y, 0.0, 10.0]})
        applied = []
        for turn in (0.7, 0.35, 0.0, -0.7, -0.7):
            obs, *_ = e.step(np.array([0.0, turn], np.float32))
            applied.append(float(obs[57]) * 0.7)
        assert applied == pytest.approx([0.04, 0.06, 0.06, 0.02, -0.02], abs=1e-6)
        controls = e.controls(np.array([1.0, 0.35]))
        assert controls.tolist() == pytest.approx([1.0, 0.0], abs=1e-6)
        np.testing.assert_allclose(e.command(controls), [1.0, 0.35], atol=1e-9)
        np.testing.assert_allclose(e.command([0.5, -0.02]), [0.5, 0.0], atol=1e-5)
    finally:
        e.close()


def test_the_shield_corrects_a_rate_command_in_wheel_angles():
    """ShieldWrapper hands the shield the wheel angle a turn leads to and the env the turn that
    reaches the shield's angle: what the env applies is the record's action."""
    from pabal.shield import SafetyShield
    from pabal.shield.gym_wrapper import ShieldWrapper

    base = OnRampMergeEnv(density="dense", steer_rate=0.4, steer_command="rate")
    env = ShieldWrapper(base, SafetyShield(lam=0.5, footprint=True))
    try:
        env.reset(seed=3)
        statuses = set()
        for _ in range(40):
            before = base.controls(np.zeros(2))[1]  # the wheel angle applied last
            obs, _, terminated, truncated, info = env.step(np.array([3.0, 0.7], np.float32))
            record = info["shield"]
            statuses.add(record["status"])
            assert record["proposed_action"][1] == pytest.approx(before + 0.04, abs=1e-6)
            assert float(obs[57]) * 0.7 == pytest.approx(record["action"][1], abs=1e-6)
            if terminated or truncated:
                break
        assert "corrected" in statuses or "infeasible" in statuses
    finally:
        env.close()


def test_exploring_starts_put_the_ego_in_the_merge_zone_clear_of_traffic():
    e = OnRampMergeEnv(density="dense", exploring_starts=1.0)
    try:
        e.reset(seed=3)
        starts = []
        for _ in range(12):
            _obs, info = e.reset()
            x, y, phi, v = info["ego_state"]
            starts.append(x > G.merge_x)
            assert info["exploring_start"] == starts[-1]
            if x <= G.merge_x:
                continue  # no clear spot in EXPLORE_TRIES draws: the ramp, as without
            assert G.merge_x + 5.0 <= x <= G.accel_end_x - 30.0
            assert G.accel_center_y <= y <= G.lane_center_y(1)
            assert abs(phi) <= 0.05 and 10.0 <= v <= 25.0
            for ox, oy, *_ in e.world().others:
                assert not (abs(oy - y) < 3.75 and -30.0 < ox - x < 15.0)
            run(e, [[0.0, 0.0]] * 3)
        assert sum(starts) >= 9
    finally:
        e.close()


def test_a_seeded_reset_starts_on_the_ramp_whatever_the_exploring_share(env):
    exploring = OnRampMergeEnv(exploring_starts=1.0, backend="traci")
    try:
        for seed in (0, 1):
            a, _ = env.reset(seed=seed)
            b, info = exploring.reset(seed=seed)
            assert np.array_equal(a, b) and not info["exploring_start"]
    finally:
        exploring.close()


def test_exploring_starts_take_the_given_share_of_resets():
    e = OnRampMergeEnv(lane_rates=EMPTY, exploring_starts=0.25)
    try:
        e.reset(seed=0)
        merged = [e.reset()[1]["ego_state"][0] > G.merge_x for _ in range(200)]
        assert 30 <= sum(merged) <= 70  # binomial(200, 0.25): mean 50, sd 6.1
    finally:
        e.close()


@pytest.mark.parametrize("share", [-0.1, 1.5, float("nan"), True, "half"])
def test_exploring_starts_must_be_a_share(share):
    with pytest.raises(ValueError, match="exploring_starts"):
        OnRampMergeEnv(exploring_starts=share)
