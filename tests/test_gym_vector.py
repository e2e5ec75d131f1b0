"""The native vector environment (sims.gym.FbmmVectorEnv) and the native step of the single one (fbmm.vector).

References: the single environment seeded alike (environment i of a vector environment must equal it bit for bit:
observations, rewards, terminations, truncations, across autoresets and a divergence); the single environment's
Python reference path (``native_step=False``: the agent's part in Python, the reward from Pinocchio's Python
bindings and numpy), which the native observation equals bit for bit and the native reward to 1e-12 (numpy's dot
and norm of 2- and 3-vectors go through BLAS, whose summation order and fused multiply-adds may differ from the
C++'s plain loop, built without contraction); Gymnasium's vector API and its checks that apply to vector
environments (spaces, seeding determinism, data not reused, autoreset mode).
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

import sims.gym  # noqa: F401 - registers the environments
from fbmm.errors import ParameterError
from sims.gym import ENV_IDS, FbmmEnv, FbmmVectorEnv
from sims.gym_control import ActionLimits

FAST = {"approach_start": 0.1, "approach_end": 0.6}
NOISY = {"noise_q": 1e-4, "noise_v": 1e-3, "noise_force": 0.05, "noise_accel": 0.1}


def single_runs(n: int, seed: int, actions: np.ndarray, **kwargs) -> list[list[tuple]]:
    """n single environments seeded seed + i, stepped with actions[:, i], reset (unseeded) when an episode ends."""
    out = []
    for i in range(n):
        env = FbmmEnv(**kwargs)
        obs, _ = env.reset(seed=seed + i)
        rows = [(obs, 0.0, False, False)]
        done = False
        for a in actions[:, i]:
            if done:
                obs, _ = env.reset()
                rows.append((obs, 0.0, False, False))
                done = False
                continue
            obs, r, term, trunc, _ = env.step(a)
            rows.append((obs, float(r), term, trunc))
            done = term or trunc
        out.append(rows)
    return out


def vector_run(n: int, seed: int, actions: np.ndarray, threads: int, **kwargs) -> list[list[tuple]]:
    envs = FbmmVectorEnv(n, threads=threads, **kwargs)
    obs, info = envs.reset(seed=seed)
    assert info == {}
    rows = [[(obs[i], 0.0, False, False)] for i in range(n)]
    for a in actions:
        obs, r, term, trunc, info = envs.step(a)
        for i in range(n):
            rows[i].append((obs[i], float(r[i]), bool(term[i]), bool(trunc[i])))
    envs.close()
    return rows


def assert_same(mine: list[tuple], ref: list[tuple], label: str) -> None:
    assert len(mine) == len(ref)
    for k, (a, b) in enumerate(zip(mine, ref, strict=True)):
        assert np.array_equal(a[0], b[0]), f"{label}: observation of step {k}"
        assert a[1:] == b[1:], f"{label}: reward/flags of step {k}: {a[1:]} != {b[1:]}"


@pytest.mark.parametrize("threads", [1, 2])
def test_env_i_equals_a_single_env_seeded_alike_bit_for_bit(threads: int) -> None:
    """Noise on every channel, random actions, episodes of 30 periods: 70 steps cross two autoresets."""
    n, seed = 3, 7
    kwargs = {"scenario": "planar", "action": "force", "duration": 0.03, **NOISY}
    actions = np.random.default_rng(0).uniform(-6, 6, size=(70, n, 1))  # beyond the box: clipped
    ref = single_runs(n, seed, actions, **kwargs)
    mine = vector_run(n, seed, actions, threads, **kwargs)
    for i in range(n):
        assert_same(mine[i], ref[i], f"env {i}")
    assert sum(r[3] for r in ref[0]) == 2  # two truncations, each followed by an autoreset


def test_divergence_terminates_autoresets_and_matches_the_single_env() -> None:
    kwargs = {"scenario": "planar", "action": "residual", "duration": 2.0,
              "limits": ActionLimits(max_residual_torque=5e4)}
    actions = np.zeros((600, 2, 2))
    actions[:, 0] = [5e4, -5e4]
    ref = single_runs(2, 0, actions, **kwargs)
    mine = vector_run(2, 0, actions, 2, **kwargs)
    ended = [k for k, row in enumerate(ref[0]) if row[2]]
    assert ended, "env 0 diverges"
    k = ended[0]
    assert ref[0][k][1] < -100 and not ref[0][k][3]  # the penalty for the time left
    assert mine[0][k + 1][1:] == (0.0, False, False)  # next step: the autoreset
    for i in range(2):
        assert_same(mine[i], ref[i], f"env {i}")


@pytest.mark.parametrize(("name", "mode", "overrides"), [
    ("planar", "force", {**FAST, "duration": 0.9, **NOISY}),
    ("planar", "residual", {**FAST, "duration": 0.9}),
    ("planar", "gains", {**FAST, "duration": 0.9}),
    ("spatial", "gains", {"approach_start": 0.2, "approach_end": 1.4, "duration": 1.5})])
def test_native_step_equals_the_python_reference(name: str, mode: str, overrides: dict) -> None:
    """Observation bit for bit (the same physics), reward and costs to 1e-12 (see the module docstring)."""
    native, python = FbmmEnv(name, mode, **overrides), FbmmEnv(name, mode, native_step=False, **overrides)
    box = native.action_space
    rng = np.random.default_rng(1)
    obs_n, _ = native.reset(seed=3)
    obs_p, _ = python.reset(seed=3)
    assert np.array_equal(obs_n, obs_p)
    contact = False
    while True:
        a = rng.uniform(box.low - 0.2 * (box.high - box.low), box.high)
        obs_n, r_n, term_n, trunc_n, info_n = native.step(a)
        obs_p, r_p, term_p, trunc_p, info_p = python.step(a)
        assert np.array_equal(obs_n, obs_p)
        assert (term_n, trunc_n) == (term_p, trunc_p)
        assert r_n == pytest.approx(r_p, rel=1e-12, abs=1e-15)
        for key in ("base", "force", "track", "effort"):
            assert info_n["costs"][key] == pytest.approx(info_p["costs"][key], rel=1e-12, abs=1e-15), key
        contact = contact or info_n["costs"]["force"] != 0.0
        if term_n or trunc_n:
            break
    assert contact  # the episode reached the surface: the force cost was exercised
    m_n, m_p = info_n["metrics"], info_p["metrics"]
    for key in ("contact_onset_s", "peak_active_force_contact_N", "status"):
        assert m_n[key] == m_p[key], key
    res_n, res_p = native.episode_result(), python.episode_result()
    assert len(res_n) == len(res_p)
    for key in ("t", "q", "v", "tau", "active.avee", "contact_normal_force"):
        assert np.array_equal(res_n.arrays[key], res_p.arrays[key]), key


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_make_vec_vector_entry_point(env_id: str) -> None:
    envs = gymnasium.make_vec(env_id, num_envs=4, vectorization_mode="vector_entry_point", duration=0.02)
    try:
        assert isinstance(envs.unwrapped, FbmmVectorEnv)
        assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        single = gymnasium.make(env_id, duration=0.02)
        n_obs = single.observation_space.shape[0]
        assert envs.single_observation_space == single.observation_space
        assert envs.single_action_space == single.action_space
        assert envs.observation_space.shape == (4, n_obs) and envs.action_space.shape == (4, 1)
        obs, _ = envs.reset(seed=0)
        assert obs.dtype == np.float64 and envs.observation_space.contains(obs)
        for _ in range(25):  # past the 19-step episodes
            obs, rew, term, trunc, info = envs.step(envs.action_space.sample())
            assert envs.observation_space.contains(obs) and rew.shape == (4,) and rew.dtype == np.float64
            assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and info == {}
        single.close()
    finally:
        envs.close()


def test_gymnasium_checks_that_apply_to_vector_envs() -> None:
    """Seeded reset and step determinism, data not reused between calls, spaces batched from the single ones."""
    from gymnasium.vector.utils import batch_space

    make = lambda: FbmmVectorEnv(3, duration=0.05, **NOISY)  # noqa: E731
    a, b = make(), make()
    assert a.observation_space == batch_space(a.single_observation_space, 3)
    assert a.action_space == batch_space(a.single_action_space, 3)
    oa, _ = a.reset(seed=123)
    ob, _ = b.reset(seed=123)
    assert data_equivalence(oa, ob, exact=True)
    a.action_space.seed(5)
    acts = [a.action_space.sample() for _ in range(10)]
    prev = oa
    for act in acts:
        ra, rb = a.step(act), b.step(act)
        assert data_equivalence(ra, rb, exact=True)
        assert ra[0] is not prev and not np.shares_memory(ra[0], prev)  # copy=True: a new array every call
        prev = ra[0]
    oc, _ = a.reset(seed=124)
    assert not data_equivalence(oc, oa)  # another seed, other noise
    again, _ = a.reset(seed=123)
    assert data_equivalence(again, oa, exact=True)


def test_seed_lists_and_unseeded_resets_follow_each_env_generator() -> None:
    envs = FbmmVectorEnv(2, duration=0.02, **NOISY)
    listed, _ = envs.reset(seed=[10, 20])
    single = FbmmEnv(duration=0.02, **NOISY)
    assert np.array_equal(listed[1], single.reset(seed=20)[0])
    nxt, _ = envs.reset()  # continues each generator, as FbmmEnv.reset() does
    assert np.array_equal(nxt[1], single.reset()[0])


def test_bad_input_is_named() -> None:
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ParameterError, match="num_envs"):
            FbmmVectorEnv(bad)
    with pytest.raises(ParameterError, match="engine"):
        FbmmVectorEnv(2, engine="reference")
    with pytest.raises(ParameterError, match="threads"):
        FbmmVectorEnv(2, threads=0)
    with pytest.raises(ParameterError, match="render_mode"):
        FbmmVectorEnv(2, render_mode="human")
    with pytest.raises(ParameterError, match="num_envs"):
        gymnasium.make_vec("fbmm/PlanarRoof-v0", num_envs=0, vectorization_mode="vector_entry_point")
    envs = FbmmVectorEnv(2, duration=0.02)
    with pytest.raises(ParameterError, match="reset"):
        envs.step(np.zeros((2, 1)))
    envs.reset(seed=0)
    for bad in (np.zeros((3, 1)), np.zeros(2), np.zeros((2, 2)), np.array([[0.0], [np.nan]]), "x"):
        with pytest.raises(ParameterError, match="actions"):
            envs.step(bad)
    with pytest.raises(ParameterError, match="seed"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ParameterError, match="options"):
        envs.reset(options={"x": 1})
    envs.step(np.zeros((2, 1)))  # still steps after the refused calls
