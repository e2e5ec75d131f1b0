"""The Gymnasium environments (sims.gym): API conformance, physics identical to fbmm.simulate, honest rewards.

References: Gymnasium's own checker; the simulator's recorder (the environment's per-period samples must equal a
``fbmm.simulate`` run of the same scenario bit for bit); the reward recomputed from the recorded state by
hand (base velocity from v, force error from the normal force, tracking error from the EE position and the
trajectory); the configured sensor-noise level (the observation's difference from the true state).
"""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sims.gym  # noqa: F401 - registers the environments
from fbmm.errors import ParameterError
from fbmm.result import Result
from fbmm.run_metrics import run_metrics
from sims.gym import ENV_IDS, FbmmEnv, RewardScales
from sims.gym_control import ActionLimits
from sims.scenario import load_scenario, run

#: Gymnasium's recommendations that physical units contradict by design (documented in docs/gym.md).
EXPECTED_WARNINGS = ("symmetric and normalized space", "minimum value is -infinity", "maximum value is infinity")
#: Planar episodes with the contact early (about 0.45 s) and short.
FAST = {"approach_start": 0.1, "approach_end": 0.6}


def run_episode(env: FbmmEnv, action, seed: int = 0) -> tuple[list[np.ndarray], list[float], dict]:
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    while True:
        obs, reward, terminated, truncated, info = env.step(np.asarray(action(obs) if callable(action) else action))
        observations.append(obs)
        rewards.append(float(reward))
        if terminated or truncated:
            return observations, rewards, info


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_check_env(env_id: str) -> None:
    env = gymnasium.make(env_id, duration=0.03)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # includes a render_mode="human" copy (loopback meshcat) and close twice
    env.close()
    unexpected = [str(w.message) for w in caught if not any(s in str(w.message) for s in EXPECTED_WARNINGS)]
    assert not unexpected


def test_module_id_makes_without_prior_import() -> None:
    code = ("import gymnasium; env = gymnasium.make('sims.gym:fbmm/PlanarRoof-v0', duration=0.01); "
            "obs, _ = env.reset(seed=0); print(obs.shape, env.unwrapped.mode)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "(19,) force"


def test_async_vector_env_of_four() -> None:
    envs = gymnasium.vector.AsyncVectorEnv([lambda: gymnasium.make("sims.gym:fbmm/PlanarRoof-v0", duration=0.01)]
                                           * 4)
    try:
        obs, _ = envs.reset(seed=[0, 1, 2, 3])
        assert obs.shape == (4, 19)
        actions = np.array([[0.0], [1.0], [-1.0], [2.0]])
        for _ in range(12):  # past the end of the 10-period episodes: autoreset
            obs, rewards, terminated, truncated, infos = envs.step(actions)
            assert obs.shape == (4, 19) and rewards.shape == (4,) and np.all(np.isfinite(obs))
        assert not terminated.any()
    finally:
        envs.close()


def test_same_seed_same_episode_bit_for_bit_with_noise() -> None:
    noisy = {"duration": 0.2, "noise_q": 1e-4, "noise_v": 1e-3, "noise_force": 0.05, "noise_accel": 0.1}
    rng = np.random.default_rng(3)
    actions = rng.uniform(-2, 2, size=(199, 1))
    it = iter(actions)
    a = run_episode(FbmmEnv("planar", **noisy), lambda _o: next(it), seed=11)
    it = iter(actions)
    b = run_episode(FbmmEnv("planar", **noisy), lambda _o: next(it), seed=11)
    it = iter(actions)
    c = run_episode(FbmmEnv("planar", **noisy), lambda _o: next(it), seed=12)
    assert np.array_equal(np.array(a[0]), np.array(b[0])) and a[1] == b[1]
    assert not np.array_equal(np.array(a[0]), np.array(c[0]))
    # A second reset of the same env with the seed again gives the same start.
    env = FbmmEnv("planar", **noisy)
    first, _ = env.reset(seed=5)
    env.step(np.array([1.0]))
    again, _ = env.reset(seed=5)
    assert np.array_equal(first, again)


def test_observation_is_the_measurement_not_the_state() -> None:
    """Noise-free: the observation equals the true state at its time; with noise: differs by the noise level."""
    for noise_q in (0.0, 1e-3):
        env = FbmmEnv("planar", duration=0.3, noise_q=noise_q)
        observations, _, _ = run_episode(env, np.zeros(1))
        result = env.episode_result()
        obs = np.array(observations)
        rows = np.searchsorted(result.t, obs[:, 0])
        assert np.array_equal(result.t[rows], obs[:, 0])  # each observation's time is a sample time
        q_obs = obs[:, 1:5]
        diff = q_obs - result.q[rows]
        if noise_q == 0.0:
            assert np.array_equal(q_obs, result.q[rows])
        else:
            assert np.all(np.abs(diff) > 0)
            assert np.std(diff) == pytest.approx(noise_q, rel=0.1)


#: Spatial episodes with the wall reached at about 1.3 s (the circle starts after the episode).
SPATIAL_FAST = {"approach_start": 0.2, "approach_end": 1.4, "circle_start": 1.6}


@pytest.mark.parametrize(("name", "mode", "action", "vibration", "overrides"), [
    ("planar", "gains", [0.6, 7.0, 1.0], "avee", {**FAST, "duration": 1.2}),
    ("planar", "force", [0.0], "none", {**FAST, "duration": 1.2}),
    ("planar", "residual", [0.0, 0.0], "none", {**FAST, "duration": 1.2}),
    ("spatial", "gains", [0.6, 7.0, 1.0], "avee", {**SPATIAL_FAST, "duration": 1.6})])
def test_episode_equals_simulate(name: str, mode: str, action: list[float], vibration: str, overrides: dict) -> None:
    """The paper's AVEE gains held (or the neutral action) reproduce fbmm.simulate of the scenario bit for bit."""
    env = FbmmEnv(name, mode, **overrides)
    _, _, info = run_episode(env, np.array(action))
    mine = env.episode_result()
    ref = run(load_scenario(name, vibration, **overrides))
    assert len(mine) == len(ref) - 1  # the episode ends at the state of the last sample, not yet evaluated
    common = set(mine.arrays) & set(ref.arrays)
    assert {"q", "v", "tau", "ee_position", "contact_normal_force", "active.avee", "info.e"} <= common
    for key in common:
        assert np.array_equal(mine.arrays[key], ref.arrays[key][:-1]), key
    m, r = info["metrics"], run_metrics(Result({k: v[:-1] for k, v in ref.arrays.items()}, ref.meta))
    for key in ("contact_onset_s", "contact_force_steady_N", "peak_active_force_contact_N",
                "ee_tangential_rms_error_m", "base_vibration_rms_after_contact_m"):
        assert m[key] == r[key], key
    assert m["contact_onset_s"] is not None
    if name == "spatial":  # friction on the wall (mu = 0.3): the friction channel lines up too
        assert np.abs(ref.contact_friction).max() > 0


def test_reward_recomputed_from_the_recorded_state() -> None:
    scales = RewardScales()
    env = FbmmEnv("planar", "force", duration=0.9, **FAST)
    rng = np.random.default_rng(0)
    actions = iter(rng.uniform(-3, 3, size=(899, 1)))
    _, rewards, info = run_episode(env, lambda _o: next(actions))
    res = env.episode_result()
    sc = env.scenario
    T = env.control_period
    iy = sc.robot.q_names.index("y")
    # The record has one row per integration step (the period's start state and what was applied from it): row 0
    # is the reset's period, row i + 1 step i's. rewards[i] is of the state that ends step i, row i + 2 (the last
    # reward's state ends the episode and has no row); its effort is the AVEE force applied over step i, row i + 1.
    base = np.abs(res.v[2:, iy])  # the planar suspension point moves with the base coordinate y (vertical)
    fn = res.contact_normal_force[2:]
    force = np.where(np.maximum.accumulate(fn > 0), fn - sc.params["F_d"], 0.0)
    x_d = np.array([sc.trajectory.evaluate(t)[0] for t in res.t[2:]])
    track = np.abs(res.ee_position[2:, 0] - x_d[:, 0])  # roof normal is z: tangential = world x
    effort = np.abs(res.arrays["active.avee"][1:-1, 0])
    expected = -T * ((base / scales.base) ** 2 + (force / (scales.force * sc.params["F_d"])) ** 2
                     + (track / scales.track) ** 2 + (effort / scales.effort) ** 2)
    assert fn.max() > 0  # the episode reaches the roof
    np.testing.assert_allclose(rewards[:-1], expected, rtol=1e-9, atol=1e-15)
    assert info["metrics"]["return"] == pytest.approx(sum(rewards), rel=1e-12)


def test_divergence_terminates_with_the_penalty_and_keeps_the_record() -> None:
    env = FbmmEnv("planar", "residual", duration=2.0, limits=ActionLimits(max_residual_torque=5e4))
    env.reset(seed=0)
    total = 0
    for _ in range(2000):
        obs, reward, terminated, truncated, info = env.step(np.array([5e4, -5e4]))
        total += 1
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert "diverged" in info and info["metrics"]["status"] == "diverged"
    assert reward == pytest.approx(-RewardScales().divergence_cost_rate * (2.0 - (total) * env.control_period))
    assert np.all(np.isfinite(obs))
    # The reset's period and every step up to the divergence: a state the energy bound catches at the start of a
    # step is not recorded, a step that ends non-finite keeps its row.
    record = env.episode_result()
    assert len(record) in (total, total + 1) and np.all(np.isfinite(record.q))
    with pytest.raises(ParameterError, match="reset"):
        env.step(np.zeros(2))


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ParameterError, match="action"):
        FbmmEnv("planar", "torque")
    with pytest.raises(ParameterError, match="seed"):
        FbmmEnv("planar", seed=3)
    with pytest.raises(ParameterError, match="vibration"):
        FbmmEnv("planar", "force", vibration="avee")
    with pytest.raises(ParameterError, match="engine"):
        FbmmEnv("planar", engine="warp")
    with pytest.raises(ParameterError, match="render_mode"):
        FbmmEnv("planar", render_mode="rgb_array")
    with pytest.raises(ParameterError, match="max_gains"):
        ActionLimits(max_gains=(1.0, -2.0, 3.0))
    env = FbmmEnv("planar", duration=0.05)
    with pytest.raises(ParameterError, match="reset"):
        env.step(np.zeros(1))
    env.reset(seed=0)
    for bad in (np.array([np.nan]), np.zeros(2)):
        with pytest.raises(ParameterError, match="action"):
            env.step(bad)


def test_actions_are_clipped_to_the_box_in_physical_units() -> None:
    env = FbmmEnv("planar", "gains", duration=0.05)
    assert env.action_names == ["K_eI [kg]", "K_eD [N·s/m]", "K_eP [N/m]"]
    assert env.action_space.low.tolist() == [0.0, 0.0, 0.0] and env.action_space.high.tolist() == [3.0, 70.0, 10.0]
    for native_step in (True, False):
        env = FbmmEnv("planar", "gains", duration=0.05, native_step=native_step)
        env.reset(seed=0)
        env.step(np.array([100.0, -5.0, 4.0]))
        assert env.held_action is not None and env.held_action.tolist() == [3.0, 0.0, 4.0]
    residual = FbmmEnv("planar", "residual", duration=0.05)
    # 10 % of the largest gravity torque of the arm at the start pose (planar: 4.92 N·m at the shoulder)
    assert residual.action_space.high == pytest.approx([0.4925, 0.4925], abs=1e-4)


def test_replay_of_an_episode(tmp_path) -> None:
    env = FbmmEnv("planar", duration=0.1)
    run_episode(env, np.zeros(1))
    path = env.save_replay(tmp_path / "episode.html")
    assert path.is_file() and path.stat().st_size > 1000


def test_human_render_is_the_loopback_live_view(capsys) -> None:
    env = FbmmEnv("planar", duration=0.5, render_mode="human")
    env.reset(seed=0)
    view = env._view
    assert view is not None and view.server.running
    assert "live view at http://127.0.0.1:" in capsys.readouterr().out
    frames = []
    original = view.viz.display
    view.viz.display = lambda q: (frames.append(np.array(q)), original(q))
    for _ in range(499):
        env.step(np.zeros(1))
    assert 13 <= len(frames) <= 16  # at most 30 frames per simulated second, the state's q drawn
    recorded = env.episode_result().q
    assert all(any(np.array_equal(f, q) for q in recorded) for f in frames)  # each frame is a true state
    env.close()
    assert not view.server.running and env._view is None
