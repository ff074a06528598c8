"""The Gymnasium environments (riskmpc.envs): registration, check_env on every one, spaces, the observation
vector, the CrowdNav reward, termination and truncation, reset options, rendering, and the planner as a policy."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import riskmpc.envs as envs  # noqa: E402
from riskmpc.bench.suites import builtin_suites, load_suite, make_episode  # noqa: E402
from riskmpc.envs import PAD_VALUE, PlannerPolicy, RewardConfig, RiskMPCEnv, estimate_velocity  # noqa: E402
from riskmpc.envs.features import feature_names, observation_bounds, observation_vector  # noqa: E402
from riskmpc.scenario import load_config  # noqa: E402
from riskmpc.types import Observation, RobotState, Track  # noqa: E402


def _make(env_id: str, **kwargs: object) -> RiskMPCEnv:
    try:
        env = gym.make(env_id, **kwargs)
    except ImportError as exc:  # an optional dependency of the suite (e.g. pysocialforce) is missing
        pytest.skip(f"{env_id} needs an optional dependency: {exc}")
    return env.unwrapped  # type: ignore[no-any-return]


# ------------------------------------------------------------------ registration and check_env
def test_every_builtin_suite_and_the_paper_and_crossing_envs_are_registered() -> None:
    ids = set(envs.registered_env_ids())
    assert {"riskmpc/Paper-v0", "riskmpc/Crossing-v0", "riskmpc/PaperScenario-v0", "riskmpc/Suite-v0"} <= ids
    for suite in builtin_suites():
        assert envs.env_id(suite) in ids
        assert envs.env_id(suite) in gym.registry
    assert envs.env_id("crossing10-visible") == "riskmpc/Crossing10Visible-v0"
    with pytest.raises(ValueError, match="cannot name"):
        envs.env_id("--")


@pytest.mark.parametrize("env_id", envs.registered_env_ids())
def test_check_env_passes(env_id: str) -> None:
    env = _make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    # the only remark allowed: the action box is in physical units (m/s, rad/s), not normalised to [-1, 1]
    others = [str(w.message) for w in caught if "normalized space" not in str(w.message)]
    assert others == []
    env.close()


def test_make_through_the_module_prefix_imports_the_envs() -> None:
    code = ("import gymnasium as gym; e = gym.make('riskmpc.envs:riskmpc/PaperScenario-v0'); "
            "print(e.observation_space.shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(37,)"


def test_core_package_does_not_import_gymnasium() -> None:
    code = ("import sys, riskmpc, riskmpc.planning.planner, riskmpc.world.simulator, riskmpc.bench.suites; "
            "print('gymnasium' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ------------------------------------------------------------------ spaces and the observation vector
def test_spaces_follow_the_planner_limits() -> None:
    env = RiskMPCEnv("paper", k_nearest=3)
    p = env.planner_config
    np.testing.assert_array_equal(env.action_space.low, np.float32([p.v_min, -p.w_max]))
    np.testing.assert_array_equal(env.action_space.high, np.float32([p.v_max, p.w_max]))
    assert env.observation_space.shape == (7 + 6 * 3,)
    assert env.observation_space.dtype == np.float32
    assert len(env.feature_names) == 25
    assert env.feature_names[7:13] == [f"person0.{f}" for f in ("dx", "dy", "dvx", "dvy", "radius", "present")]


def _obs(heading: float = 0.0, v: float = 0.0) -> Observation:
    near = Track(id=4, times=[0.0, 0.5, 1.0], positions=[[2.0, 1.0], [2.25, 1.0], [2.5, 1.0]], radius=0.35)
    far = Track(id=2, times=[1.0], positions=[[-5.0, 1.0]], radius=0.3)
    return Observation(time=1.0, robot=RobotState(x=1.0, y=1.0, heading=heading, v=v, w=0.1), goal=(4.0, 5.0),
                       tracks=[far, near])


def test_observation_vector_by_hand() -> None:
    vec = observation_vector(_obs(v=1.0), 3)
    assert vec.dtype == np.float32 and vec.shape == (25,)
    np.testing.assert_allclose(vec[:5], [1.0, 1.0, 0.0, 1.0, 0.1], atol=1e-6)
    np.testing.assert_allclose(vec[5:7], [3.0, 4.0], atol=1e-6)
    # nearest first: the walker 1.5 m ahead moving +x at 0.5 m/s, relative velocity 0.5 - 1.0
    np.testing.assert_allclose(vec[7:13], [1.5, 0.0, -0.5, 0.0, 0.35, 1.0], atol=1e-6)
    # the one-point track: velocity unknown (0), relative velocity -robot velocity
    np.testing.assert_allclose(vec[13:19], [-6.0, 0.0, -1.0, 0.0, 0.3, 1.0], atol=1e-6)
    assert np.all(vec[19:25] == PAD_VALUE)  # the empty slot, present = 0


def test_observation_vector_in_the_robot_frame() -> None:
    vec = observation_vector(_obs(heading=math.pi / 2), 1, frame="robot")
    # heading +y: the goal (3, 4) world lies 4 ahead and 3 to the right; the walker 1.5 m to the right
    np.testing.assert_allclose(vec[5:7], [4.0, -3.0], atol=1e-6)
    np.testing.assert_allclose(vec[7:11], [0.0, -1.5, 0.0, -0.5], atol=1e-6)
    with pytest.raises(ValueError, match="frame"):
        observation_vector(_obs(), 1, frame="map")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="k_nearest"):
        observation_vector(_obs(), -1)


def test_observation_vector_is_clipped_into_its_bounds() -> None:
    obs = Observation(time=0.0, robot=RobotState(x=5000.0, y=0.0, heading=7.0, v=99.0), goal=(0.0, 0.0))
    vec = observation_vector(obs, 2)
    low, high = observation_bounds(2)
    assert np.all(vec >= low) and np.all(vec <= high)
    assert -math.pi < vec[2] <= np.float32(math.pi)  # wrapped heading
    assert feature_names(0) == ["x", "y", "heading", "v", "w", "goal_dx", "goal_dy"]


@settings(max_examples=60, deadline=None)
@given(vx=st.floats(-3, 3), vy=st.floats(-3, 3), n=st.integers(2, 8),
       gaps=st.lists(st.floats(0.05, 0.5), min_size=7, max_size=7))
def test_estimate_velocity_recovers_constant_velocity(vx: float, vy: float, n: int, gaps: list[float]) -> None:
    t = np.concatenate([[0.0], np.cumsum(gaps[: n - 1])])
    pos = np.column_stack([1.0 + vx * t, -2.0 + vy * t])
    track = Track(id=0, times=t, positions=pos)
    np.testing.assert_allclose(estimate_velocity(track, window=n), [vx, vy], atol=1e-8)


def test_estimate_velocity_edge_cases() -> None:
    assert np.all(estimate_velocity(Track(id=0, times=[0.0], positions=[[1.0, 2.0]])) == 0.0)
    with pytest.raises(ValueError, match="window"):
        estimate_velocity(Track(id=0, times=[0.0], positions=[[1.0, 2.0]]), window=1)


def test_people_velocities_come_from_the_tracks_not_the_truth() -> None:
    walkers = [{"kind": "constant_velocity", "start": [4.0, 2.0], "velocity": [-0.5, 0.2], "radius": 0.3},
               {"kind": "constant_velocity", "start": [3.0, 5.0], "velocity": [0.3, -0.6], "radius": 0.4}]
    env = RiskMPCEnv(scenario=_scenario(moving_obstacles=walkers, goal=[8.0, 8.0]), k_nearest=3)
    env.reset(seed=0)
    for _ in range(6):
        vec, _, _, _, info = env.step(np.array([0.3, 0.0]))
    obs = info["observation"]
    assert len(obs.tracks) == 2 and vec[7 + 6 * 2 + 5] == 0.0  # two people tracked, the third slot empty
    v_robot = np.array([obs.robot.v * math.cos(obs.robot.heading), obs.robot.v * math.sin(obs.robot.heading)])
    assert env.world is not None
    truth = env.world.obstacles.velocities
    for i, track in enumerate(envs.features.nearest_tracks(obs, 3)):
        dv = vec[7 + 6 * i + 2: 7 + 6 * i + 4]
        np.testing.assert_allclose(dv, estimate_velocity(track) - v_robot, atol=1e-5)
        # the tracker's 3 cm position noise: the estimate is near the truth, not equal to it
        assert 0.0 < np.abs(dv + v_robot - truth[track.id]).max() < 0.5


# ------------------------------------------------------------------ reward, termination, truncation
def test_reward_config_is_crowdnavs() -> None:
    r = RewardConfig()
    assert (r.success_reward, r.collision_penalty, r.discomfort_dist, r.discomfort_penalty_factor) == (
        1.0, -0.25, 0.2, 0.5)
    assert r.reward(collision=True, reached=True, person_distance=-0.1, dt=0.25) == -0.25
    assert r.reward(collision=False, reached=True, person_distance=0.1, dt=0.25) == 1.0
    assert r.reward(collision=False, reached=False, person_distance=0.1, dt=0.25) == pytest.approx(-0.0125)
    assert r.reward(collision=False, reached=False, person_distance=0.2, dt=0.25) == 0.0
    assert r.reward(collision=False, reached=False, person_distance=math.inf, dt=0.25) == 0.0
    with pytest.raises(ValueError, match="discomfort_dist"):
        RewardConfig(discomfort_dist=-1.0)
    with pytest.raises(ValueError, match="success_reward"):
        RewardConfig(success_reward=math.nan)


def _scenario(**world: object) -> object:
    base = {"moving_obstacles": [], "static_obstacles": [],
            "robot": {"initial_state": [1.0, 1.0, 0.0, 0.0, 0.0], "noise_v": 0.0, "noise_w": 0.0}}
    return load_config("paper", {"steps": 40, "world": base | world})


def test_collision_terminates_with_the_penalty() -> None:
    env = RiskMPCEnv(scenario=_scenario(static_obstacles=[{"kind": "circle", "center": [2.2, 1.0], "radius": 0.5}],
                                        goal=[8.0, 1.0]))
    env.reset(seed=0)
    for _ in range(40):
        _, reward, terminated, truncated, info = env.step(np.array([1.25, 0.0]))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert reward == -0.25 and info["collision"] and info["outcome"] == "collision"


def test_goal_terminates_with_the_success_reward_even_without_stop_at_goal() -> None:
    scenario = _scenario(goal=[2.0, 1.0])
    assert not scenario.stop_at_goal  # the paper scenario runs on after the goal; the environment does not
    env = RiskMPCEnv(scenario=scenario)
    env.reset(seed=0)
    for _ in range(40):
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert reward == 1.0 and info["is_success"] and info["goal_distance"] <= 0.3


def test_time_limit_truncates_with_zero_reward() -> None:
    env = RiskMPCEnv(scenario=load_config("paper", {"steps": 3}))
    env.reset(seed=0)
    flags = [env.step(np.zeros(2))[2:4] for _ in range(3)]
    assert flags[:2] == [(False, False), (False, False)]
    assert flags[2] == (False, True)


def test_discomfort_penalty_near_a_person() -> None:
    walker = {"kind": "constant_velocity", "start": [1.75, 1.0], "velocity": [0.0, 0.0], "radius": 0.3}
    env = RiskMPCEnv(scenario=_scenario(moving_obstacles=[walker], goal=[8.0, 8.0]))
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.zeros(2))  # robot (r 0.3) 0.75 m from a 0.3 m person
    assert not terminated
    assert info["person_distance"] == pytest.approx(0.15, abs=1e-9)
    assert reward == pytest.approx((0.15 - 0.2) * 0.5 * 0.15)


# ------------------------------------------------------------------ reset, step input, render
def test_reset_options_pick_the_benchmark_episode() -> None:
    env = RiskMPCEnv("paper")
    vec_a, info_a = env.reset(options={"episode": 5})
    episode = make_episode(load_suite("paper"), 5)
    assert env.scenario == episode.scenario
    assert info_a["episode"] == 5
    vec_b, info_b = env.reset(seed=123, options={"episode": 5})
    np.testing.assert_array_equal(vec_a, vec_b)
    assert info_a["observation"] == info_b["observation"]
    with pytest.raises(ValueError, match="unknown key"):
        env.reset(options={"scenario": 1})
    with pytest.raises(ValueError, match="episode"):
        env.reset(options={"episode": -1})


def test_seeded_resets_draw_reproducible_episodes() -> None:
    env = RiskMPCEnv("paper")
    env.reset(seed=7)
    first = [env.episode] + [env.reset()[1]["episode"] for _ in range(2)]
    env.reset(seed=7)
    again = [env.episode] + [env.reset()[1]["episode"] for _ in range(2)]
    assert first == again and len(set(first)) == 3


def test_bad_actions_and_arguments() -> None:
    env = RiskMPCEnv("paper")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    env.step(np.array([99.0, -99.0]))  # clipped into the box
    assert env.world is not None
    with pytest.raises(ValueError, match="render_mode"):
        RiskMPCEnv("paper", render_mode="human")
    with pytest.raises(ValueError, match="velocity_window"):
        RiskMPCEnv("paper", velocity_window=1)
    with pytest.raises(ValueError, match="suite"):
        RiskMPCEnv(3)  # type: ignore[arg-type]


def test_suite_overrides_and_user_suites() -> None:
    env = RiskMPCEnv("paper", suite_overrides={"movers": [1, 1], "static": [0, 0]})
    env.reset(options={"episode": 0})
    assert env.world is not None and env.world.obstacles.num_obstacles == 1
    assert env.world.static_map.num_shapes == 0


def test_render_rgb_array() -> None:
    env = RiskMPCEnv("paper", render_mode="rgb_array")
    env.reset(seed=1)
    env.step(np.array([0.5, 0.2]))
    frame = env.render()
    assert frame is not None and frame.dtype == np.uint8 and frame.shape == (480, 480, 3)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10  # something is drawn
    assert RiskMPCEnv("paper").render() is None


# ------------------------------------------------------------------ the planner as a policy
def test_planner_policy_validates() -> None:
    with pytest.raises(ValueError, match="plan"):
        PlannerPolicy(object())

    class Stub:
        def plan(self, obs: Observation) -> object:
            raise AssertionError

    with pytest.raises(ValueError, match="info dict"):
        PlannerPolicy(Stub())({"observation": None})


@pytest.mark.slow
def test_planner_drives_paper_v0_to_the_goal_as_in_the_benchmark() -> None:
    from riskmpc import Planner
    from riskmpc.world.simulator import run_episode

    env = gym.make("riskmpc/Paper-v0")
    # the benchmark's settings with a budget no step reaches on a slow, shared machine: the two runs below then
    # take the same MPPI rounds and retries whatever the machine's speed
    cfg = env.unwrapped.planner_config
    cfg = cfg.model_validate({**cfg.model_dump(mode="python"),
                              "solver": {**cfg.solver.model_dump(mode="python"), "max_solve_ms": 60_000.0}})
    planner = Planner(cfg)
    policy = PlannerPolicy(planner, env.action_space)
    _, info = env.reset(options={"episode": 0})
    policy.reset()
    states = [info["observation"].robot.as_array()]
    total = 0.0
    while True:
        _, reward, terminated, truncated, info = env.step(policy(info))
        states.append(info["observation"].robot.as_array())
        total += reward
        if terminated or truncated:
            break
    assert info["outcome"] == "reached" and not info["collision"]
    assert total > 0.5  # +1 at the goal, small discomfort penalties at most
    # the same episode of the benchmark, run by run_episode: the same trajectory
    episode = make_episode(load_suite("paper"), 0)
    log = run_episode(episode.scenario, planner, seed=0, obstacles=episode.obstacles)
    assert log.outcome == "reached"
    np.testing.assert_allclose(np.array(states), log.states, atol=1e-6)
