"""The training environment: API, batched == single, reward and termination by hand."""

import math

import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

from flexarm_model import ArmModel, load_params
from flexarm_planner import observation as obsmod
from flexarm_planner.env import EnvConfig, FlexArmEnv, FlexArmVecEnv, draw_move, randomise_params

FAST = {"n_modes": 2}


def test_check_env():
    check_env(FlexArmEnv(FAST), warn=True, skip_render_check=True)


def test_batched_env_equals_single_env_step_by_step():
    n, seed = 3, 42
    vec = FlexArmVecEnv(n, FAST, seed=seed)
    obs_v = vec.reset()
    singles = [FlexArmEnv(FAST) for _ in range(n)]
    obs_s = np.array([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs_v, obs_s)
    rng = np.random.default_rng(0)
    for _ in range(12):
        a = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
        ov, rv, dv, _ = vec.step(a)
        for i, e in enumerate(singles):
            o, r, term, trunc, _ = e.step(a[i])
            np.testing.assert_allclose(ov[i], o, rtol=0, atol=1e-6)
            assert rv[i] == pytest.approx(r, rel=1e-5, abs=1e-5)
            assert bool(dv[i]) == (term or trunc)


def test_randomisation_within_ten_percent_and_fresh_per_episode():
    p = load_params()
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = randomise_params(p, rng, 0.1)
        for name in ("L", "M", "I_m", "rho", "E"):
            assert 0.9 * getattr(p, name) <= getattr(q, name) <= 1.1 * getattr(p, name)
        assert 0.9 <= q.rhoA / p.rhoA <= 1.1 and 0.9 <= q.EI / p.EI <= 1.1
    env = FlexArmEnv(FAST)
    env.reset(seed=3)
    p1 = env.task.episode_params[0]
    env.reset()
    assert env.task.episode_params[0] != p1


def test_reward_terms_by_hand_and_holding_still_at_target_reaches():
    cfg = EnvConfig(n_modes=2, randomise_fraction=0.0)
    env = FlexArmEnv(cfg)
    th0 = math.radians(30.0)
    env.reset(seed=0, options={"theta0": th0, "theta_T": th0 + math.radians(0.05)})
    # a = 0: theta_d stays at theta0; the arm starts at rest in equilibrium, so it is already "reached"
    obs, r, term, trunc, info = env.step(np.zeros(1, dtype=np.float32))
    o = env.task.loop.outputs()
    e_deg = math.degrees(env.task.theta_T[0] - o.theta[0])
    gain = ArmModel(load_params(), n_modes=2).matrices.static_tip_gain
    wdyn = o.tip_deflection_rate[0] - gain * math.sin(o.theta[0]) * o.theta_dot[0]
    expected = -5e-3 * abs(e_deg) - 1e-3 * abs(math.degrees(o.theta_dot[0])) - 0.3 * abs(wdyn) + 200.0
    assert term and not trunc and info["reached"]
    assert r == pytest.approx(expected, rel=1e-9)
    # the observation is the normalised raw state
    raw = obsmod.build_state(
        env.task.theta_T[0],
        o.theta[0],
        o.theta_dot[0],
        env.task.loop.tau[0],
        o.tip_deflection[0],
        o.tip_deflection_rate[0],
    )
    np.testing.assert_allclose(obs, obsmod.normalise(raw), atol=1e-6)


def test_leaving_the_range_fails_with_penalty():
    env = FlexArmEnv(EnvConfig(n_modes=2, randomise_fraction=0.0))
    env.reset(seed=0, options={"theta0": math.radians(0.2), "theta_T": math.radians(45.0)})
    total, term, info = 0.0, False, {}
    for _ in range(20):
        _, r, term, trunc, info = env.step(-np.ones(1, dtype=np.float32))  # full speed down
        total += r
        if term:
            break
    assert term and info["failed"] and not info["reached"]
    assert r < -199.0


def test_truncation_after_max_steps_and_autoreset():
    vec = FlexArmVecEnv(2, {"n_modes": 2, "max_episode_steps": 3}, seed=5)
    vec.reset()
    for _ in range(3):
        obs, rew, done, infos = vec.step(np.zeros((2, 1), dtype=np.float32))
    for i in range(2):
        if done[i] and not infos[i].get("is_success"):
            assert infos[i]["TimeLimit.truncated"] is True
            assert "terminal_observation" in infos[i] and infos[i]["episode"]["l"] == 3
    assert vec.task.steps.max() <= 1


def test_nan_action_holds_and_nothing_nonfinite_comes_out():
    vec = FlexArmVecEnv(2, FAST, seed=1)
    vec.reset()
    obs, rew, done, _ = vec.step(np.array([[np.nan], [np.inf]], dtype=np.float32))
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))


def test_invalid_config_refused():
    with pytest.raises(ValueError):
        EnvConfig(n_modes=0)
    with pytest.raises(ValueError):
        EnvConfig.from_dict({"no_such_key": 1})
    with pytest.raises(ValueError):
        EnvConfig(planner_dt_s=0.1005)


def _scripted_returns(T_s: float, rate_limit: float | None, n: int = 8, seed: int = 1):
    """Episode return and reach of a proportional policy a = e_T/(T θ̇_max), optionally rate-limited."""
    env = FlexArmVecEnv(n, EnvConfig(), seed=seed)
    env.reset()
    task = env.task
    a = np.zeros(n)
    ret, alive, reached = np.zeros(n), np.ones(n, bool), np.zeros(n, bool)
    for _ in range(EnvConfig().max_episode_steps):
        e = task.theta_T - task.loop.outputs().theta
        want = np.clip(e / (T_s * task.theta_dot_max), -1.0, 1.0)
        a = want if rate_limit is None else a + np.clip(want - a, -rate_limit, rate_limit)
        _, r, done, infos = env.step(a[:, None])
        ret += np.where(alive, r, 0.0)
        for i in np.flatnonzero(done & alive):
            reached[i] = infos[i]["is_success"]
            alive[i] = False
        if not alive.any():
            break
    return ret, reached


def test_smooth_scripted_policy_earns_more_and_reaches():
    # The reward must prefer a move that starts and stops smoothly (no ringing,
    # reach bonus) to the same proportional law switching its command abruptly.
    jerky_ret, jerky_reached = _scripted_returns(1.0, None)
    smooth_ret, smooth_reached = _scripted_returns(3.0, 0.05)
    assert smooth_reached.sum() >= 7 and jerky_reached.sum() <= 3
    assert smooth_ret.mean() > jerky_ret.mean() + 100.0


@pytest.mark.parametrize(("increment_deg_s", "deadband"), [(0.0, 0.0), (0.25, 0.0), (0.0, 0.3)])
def test_residual_task_planner_sees_and_plans_what_the_env_trained_on(increment_deg_s, deadband):
    # The residual task has two implementations of its step (the batched env, SACPlanner);
    # fed the same measurements and residual commands they must give the same state and θ_d.
    import math

    from flexarm_planner.planners import Observation, make_planner

    cfg = {"task": "residual_zvd", "controller": "pde_damped", "randomise_fraction": 0.0}
    cfg["residual_increment_deg_s"] = increment_deg_s
    cfg["residual_deadband"] = deadband
    scale = math.radians(increment_deg_s or 1.0)  # the exported policy's output scale
    env = FlexArmEnv(cfg)
    obs, _ = env.reset(seed=5, options={"theta0": math.radians(20.0), "theta_T": math.radians(32.0)})
    actions = np.concatenate([np.linspace(0.0, 1.0, 8), np.full(10, -0.6), np.linspace(-0.6, 0.3, 20)])
    seen = []

    def policy(state):
        seen.append(np.asarray(state, float)[0])
        return np.array([[scale * actions[len(seen) - 1]]], np.float32)

    class _P:
        metadata = {
            "config": {
                "env": {
                    "task": "residual_zvd",
                    "residual_scale_deg_s": 1.0,
                    "residual_increment_deg_s": increment_deg_s,
                    "residual_deadband": deadband,
                    "action_hold": "foh",
                    "reach_e_T_deg": 0.1,
                    "reach_theta_dot_deg_s": 0.1,
                    "reach_omega_dot_cm_s": 1.0,
                    "reach_tip_deflection_mm": 1.0,
                }
            }
        }

        def __call__(self, s):
            return policy(s)

    pl = make_planner("sac", params=env.task.nominal, policy=_P())
    pl.reset(math.radians(20.0), math.radians(32.0))
    for a in actions:
        o = env.task.loop.outputs()
        ob = Observation(
            o.theta[0], o.theta_dot[0], env.task.loop.tau[0], o.tip_deflection[0], o.tip_deflection_rate[0]
        )
        seg = pl.step(ob)
        np.testing.assert_allclose(obsmod.normalise(seen[-1], "residual_zvd"), obs, atol=1e-5)
        obs, *_ = env.step(np.array([a], np.float32))
        assert seg.theta_d[-1] == pytest.approx(env.task.theta_d[0], abs=1e-9)
        # the policy's output is float32: its rounding accumulates in the increment's sum
        assert seg.theta_d_dot[-1] == pytest.approx(env.task.theta_d_dot[0], abs=1e-8)
    assert len(seen) == len(actions)


def _zvd_by_hand(t, theta0, theta_T, params):
    """The ZVD-shaped CPT written out (Singer & Seering; CPT θ0 + Δ(3s² − 2s³)), independent of
    planners.shaped_cubic."""
    import math

    from flexarm_model.modes import clamped_tip_mass_modes

    w = float(clamped_tip_mass_modes(params, 1).omega[0])
    z = float(params.zeta)
    K = math.exp(-z * math.pi / math.sqrt(1 - z * z))
    half = math.pi / (w * math.sqrt(1 - z * z))
    T = max(1.5 * abs(theta_T - theta0) / math.radians(5.0), 1.0)
    out = np.zeros_like(t)
    for a, tk in zip(np.array([1.0, 2 * K, K * K]) / (1 + K) ** 2, (0.0, half, 2 * half)):
        s = np.clip((t - tk) / T, 0.0, 1.0)
        out += a * (theta0 + (theta_T - theta0) * (3 * s * s - 2 * s**3))
    return out


def test_residual_task_with_zero_action_is_the_zvd_reference_and_reaches_after_it():
    import math

    env = FlexArmEnv({"task": "residual_zvd", "controller": "pde_damped", "randomise_fraction": 0.0})
    th0, thT = math.radians(30.0), math.radians(42.0)
    env.reset(seed=1, options={"theta0": th0, "theta_T": thT})
    t_ref_end = 1.5 * 12.0 / 5.0 + env.task.shaper.duration_s
    for k in range(1, 120):
        _, r, term, trunc, info = env.step(np.array([0.0], np.float32))
        assert env.task.theta_d[0] == pytest.approx(
            _zvd_by_hand(np.array([0.1 * k]), th0, thT, env.task.nominal)[0], abs=1e-9
        )
        if term:
            break
    assert info["reached"] and not info["failed"]
    assert 0.1 * k >= t_ref_end - 1e-9  # the move is over only when the reference is


def test_residual_command_is_bounded_and_the_total_speed_stays_within_theta_dot_max():
    import math

    env = FlexArmVecEnv(8, {"task": "residual_zvd", "controller": "pde_damped"}, seed=3)
    env.reset()
    rng = np.random.default_rng(0)
    vmax = math.radians(5.0)
    for _ in range(60):
        env.step(rng.choice([-1.0, 1.0], size=(8, 1)).astype(np.float32))
        assert np.all(np.abs(env.task.r_prev) <= math.radians(1.0) + 1e-12)
        assert np.all(np.abs(env.task.theta_d_dot) <= vmax + 1e-9)  # at each decision


def test_residual_deadband_zeroes_small_actions_and_keeps_the_full_range():
    import math

    from flexarm_planner.planners import residual_command

    rmax = math.radians(1.0)
    a = np.array([-1.0, -0.6, -0.2, -0.1, 0.0, 0.05, 0.2, 0.6, 1.0])
    # deadband 0.2: (|a| - 0.2) / 0.8 with the sign of a, zero inside
    want = np.array([-1.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 1.0]) * rmax
    np.testing.assert_allclose(residual_command(0.0, a, rmax, 0.0, 0.2), want, atol=1e-15)
    np.testing.assert_allclose(residual_command(0.0, a, rmax, 0.0, 0.0), a * rmax, atol=1e-15)
    # with an increment the dead band applies to the change
    np.testing.assert_allclose(
        residual_command(0.1, a, rmax, 0.05, 0.2), np.clip(0.1 + 0.05 * want / rmax, -rmax, rmax)
    )
    with pytest.raises(ValueError, match="residual_deadband"):
        FlexArmEnv({"task": "residual_zvd", "residual_deadband": 1.0})


def test_residual_increment_changes_the_residual_by_at_most_its_bound_per_decision():
    import math

    inc, rmax = math.radians(0.2), math.radians(1.0)
    cfg = {"task": "residual_zvd", "controller": "pde_damped", "residual_increment_deg_s": 0.2}
    env = FlexArmVecEnv(8, cfg, seed=4)
    env.reset()
    rng = np.random.default_rng(1)
    prev = env.task.r_prev.copy()
    for _ in range(40):
        env.step(rng.uniform(-1.0, 1.0, size=(8, 1)).astype(np.float32))
        assert np.all(np.abs(env.task.r_prev - prev) <= inc + 1e-12)
        assert np.all(np.abs(env.task.r_prev) <= rmax + 1e-12)
        prev = env.task.r_prev.copy()
    # a held full action ramps the residual by the increment each decision, up to its bound
    one = FlexArmEnv({**cfg, "randomise_fraction": 0.0})
    one.reset(seed=2, options={"theta0": math.radians(60.0), "theta_T": math.radians(20.0)})
    rates = []
    for _ in range(7):
        one.step(np.array([1.0], np.float32))
        rates.append(float(one.task.r_prev[0]))
    np.testing.assert_allclose(rates, np.minimum(inc * np.arange(1, 8), rmax), atol=1e-12)


def test_sensed_tip_rate_is_the_fitted_one_and_close_to_the_truth():
    # Sensor noise on (up to 2x the simulator's): the policy's ω̇(L) is the 20 ms fit of noisy
    # samples, within ~0.2 cm/s of the true rate at the window's centre; ideal sensing gives the truth.
    import math

    cfg = {"task": "residual_zvd", "controller": "pde", "sensor_noise_max": 2.0, "randomise_fraction": 0.0}
    env = FlexArmVecEnv(16, cfg, seed=2)
    env.reset()
    errs = []
    for _ in range(30):
        obs, *_ = env.step(np.full((16, 1), 0.5, np.float32))
        raw = obs[:, 5].astype(float) * obsmod.SCALE[5] + obsmod.OFFSET[5]
        o = env.task.loop.outputs()
        errs.append(raw - o.tip_deflection_rate)
    errs = np.concatenate(errs)
    assert np.sqrt(np.mean(errs**2)) < 3e-3  # lag of 10 ms on a ring of cm/s plus noise
    assert math.isfinite(float(np.mean(errs)))
    ideal = FlexArmVecEnv(4, {**cfg, "sensor_noise_max": 0.0}, seed=2)
    ideal.reset()
    obs, *_ = ideal.step(np.zeros((4, 1), np.float32))
    o = ideal.task.loop.outputs()
    np.testing.assert_allclose(obs[:, 5] * obsmod.SCALE[5] + obsmod.OFFSET[5], o.tip_deflection_rate, atol=1e-6)


def test_log_uniform_move_sizes_follow_their_distribution_and_stay_in_range():
    lo, hi, d_min = 0.0, math.radians(90.0), math.radians(2.0)
    rng = np.random.default_rng(5)
    moves = np.array([draw_move(rng, lo, hi, d_min, "log_uniform") for _ in range(4000)])
    assert np.all((moves >= lo) & (moves <= hi))
    size = np.abs(moves[:, 1] - moves[:, 0])
    assert size.min() >= d_min - 1e-12
    # P(size <= x) = ln(x / d_min) / ln(range / d_min): a third of the moves are under 7.1 deg
    for x_deg in (4.0, 10.0, 30.0):
        expected = math.log(math.radians(x_deg) / d_min) / math.log(hi / d_min)
        assert abs(np.mean(size <= math.radians(x_deg)) - expected) < 0.03
    assert abs(np.mean(moves[:, 1] > moves[:, 0]) - 0.5) < 0.03
    # uniform ends (the paper) put far fewer moves under 10 deg
    uni = np.array([draw_move(rng, lo, hi, d_min, "uniform") for _ in range(4000)])
    assert np.mean(np.abs(uni[:, 1] - uni[:, 0]) <= math.radians(10.0)) < 0.2


def test_log_uniform_episode_draws_its_move_from_the_env_rng():
    cfg = dict(FAST, move_sizes="log_uniform", min_move_deg=2.0)
    a, b = FlexArmEnv(cfg), FlexArmEnv(cfg)
    a.reset(seed=9)
    b.reset(seed=9)
    assert a.task.theta_T[0] == b.task.theta_T[0] and a.task.ref_theta0[0] == b.task.ref_theta0[0]
    with pytest.raises(ValueError, match="move_sizes"):
        EnvConfig(move_sizes="gaussian")
    with pytest.raises(ValueError, match="move_sizes"):
        EnvConfig(move_sizes="log_uniform", min_move_deg=0.0)


def test_interval_rms_vibration_price_is_the_rms_over_the_step_samples():
    weights = dict(n_modes=2, randomise_fraction=0.0, w_e_per_deg=0.0, w_theta_dot_per_deg_s=0.0)
    weights.update(w_theta_d_ddot_per_deg_s2=0.0, w_omega_dot_per_cm_s=-1.0)
    a_env = FlexArmEnv(dict(weights, vibration_measure="interval_rms"))
    b_env = FlexArmEnv(weights)
    opts = {"theta0": math.radians(20.0), "theta_T": math.radians(60.0)}
    a_env.reset(seed=0, options=opts)
    b_env.reset(seed=0, options=opts)
    gain = ArmModel(load_params(), n_modes=2).matrices.static_tip_gain
    action = np.ones(1, dtype=np.float32)
    # the same interval by hand, one 1 ms sample at a time, on the twin
    theta_d, vel, acc, _, _ = b_env.task._plan(action.astype(float))
    rates = []
    for k in range(theta_d.shape[1]):
        o = b_env.task.loop.outputs()
        rates.append(o.tip_deflection_rate[0] - gain * math.sin(o.theta[0]) * o.theta_dot[0])
        b_env.task.loop.advance(theta_d[:, k : k + 1], vel[:, k : k + 1], acc[:, k : k + 1])
    rms_cm_s = 100.0 * math.sqrt(np.mean(np.square(rates)))
    _, r, term, _, info = a_env.step(action)
    assert not term
    assert r == pytest.approx(-rms_cm_s, rel=1e-9)
    # the decision sample alone is another figure (the paper's state)
    assert abs(info["omega_dot_dyn_cm_s"]) != pytest.approx(rms_cm_s, rel=0.05)
    with pytest.raises(ValueError, match="vibration_measure"):
        EnvConfig(vibration_measure="peak")


def test_tip_rate_window_sets_the_fit_and_its_noise():
    # The slope of a least-squares line through n samples 1 ms apart with white noise σ has the
    # standard deviation σ / (dt √(n(n²−1)/12)): 20 samples give 0.58 mm/s per 15 µm, 80 give 0.073.
    import math

    cfg = {"task": "residual_zvd", "controller": "pde", "sensor_noise_max": 1.0, "randomise_fraction": 0.0}
    for window, n in ((0.02, 20), (0.08, 80)):
        env = FlexArmVecEnv(64, {**cfg, "tip_rate_window_s": window}, seed=4)
        env.reset()
        assert env.task.n_fit == n
        env.task.noise_factor[:] = 1.0
        env.task._tail = np.zeros((64, n))  # the arm's tip held at a still ω = 0
        o = env.task.loop.outputs()
        rates = np.concatenate([env.task._sensed(o)[1] for _ in range(20)])
        expected = env.task.sigma_tip_m / (1e-3 * math.sqrt(n * (n * n - 1) / 12))
        assert np.std(rates) == pytest.approx(expected, rel=0.08)
    with pytest.raises(ValueError, match="tip_rate_window_s"):
        EnvConfig(tip_rate_window_s=0.1, latency_max_samples=3)  # 100 samples, 97 left after the latency
    with pytest.raises(ValueError, match="tip_rate_window_s"):
        EnvConfig(tip_rate_window_s=0.001)
