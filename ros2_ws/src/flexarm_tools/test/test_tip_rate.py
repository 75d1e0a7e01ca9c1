"""The tip rate of a bag (flexarm analyze): the zero-phase smoothing derivative
against signals whose derivative is known in closed form, and a bag written
with rosbags that carries a known sinusoidal tip motion, noise on the measured
ω(L), the exact ω̇(L) as ground truth and an observer topic.

References are independent of the code under test: analytic derivatives, and
the noise rms predicted from the filter's textbook magnitude response
|H(f)|² = 1/(1 + (f/f_c)^(2n)) (applied twice by the forward-backward pass)
and the central difference's response sin(2πf·dt)/dt, integrated numerically.
"""

import json
import math

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from synthetic_bag import TS, header, joint_state, write_message

from flexarm_tools import analyze as A

FS = 1000.0
DT = 1.0 / FS


def predicted_noise_rms(sigma, bandwidth=A.DEFAULT_RATE_BANDWIDTH_HZ, order=A.RATE_FILTER_ORDER):
    """rms of the smoothing derivative of white noise of std sigma sampled at FS."""
    f = np.linspace(0.0, FS / 2, 200001)
    h2 = 1.0 / (1.0 + (f / bandwidth) ** (2 * order))  # |H|² of one pass
    d2 = (np.sin(2 * np.pi * f * DT) / DT) ** 2  # central difference, squared
    psd = 2 * sigma**2 / FS  # one-sided white-noise PSD
    return math.sqrt(np.trapezoid(psd * h2**2 * d2, f))


def central_difference_noise_rms(sigma):
    """(x[k+1] − x[k−1]) / 2dt of white noise: variance 2σ² / (2dt)²."""
    return sigma / (math.sqrt(2) * DT)


# ---------------------------------------------------------------- smooth_rate


def test_sinusoid_and_ramp_rate_without_noise():
    t = np.arange(0, 6, DT)
    f, amp = 1.55, 5e-3
    w = amp * np.sin(2 * np.pi * f * t + 0.4) + 0.02 * t
    true = amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t + 0.4) + 0.02
    r = A.smooth_rate(t, w)
    interior = slice(int(0.3 * FS), -int(0.3 * FS))
    # gain at 1.55 Hz is |H|² = 1/(1 + 0.155^8) ≈ 1 − 3e-7; zero phase: no lag at all
    assert np.max(np.abs(r[interior] - true[interior])) < 1e-4 * amp * 2 * np.pi * f
    # the edges (no data beyond): within 15 % of the rate amplitude, as documented
    assert np.max(np.abs(r - true)) < 0.15 * amp * 2 * np.pi * f


def test_attenuation_above_the_bandwidth_follows_the_filter():
    """A 25 Hz tone comes out of the 10 Hz estimate scaled by |H(25 Hz)|²."""
    t = np.arange(0, 4, DT)
    f = 25.0
    w = 1e-4 * np.sin(2 * np.pi * f * t)
    r = A.smooth_rate(t, w)
    interior = slice(500, -500)
    expected_gain = 1.0 / (1.0 + (f / A.DEFAULT_RATE_BANDWIDTH_HZ) ** 8)
    # central difference: sin(2πf dt)/dt instead of 2πf
    amp_expected = 1e-4 * math.sin(2 * np.pi * f * DT) / DT * expected_gain
    amp = math.sqrt(2) * np.std(r[interior])
    assert amp == pytest.approx(amp_expected, rel=0.02)


@pytest.mark.parametrize("sigma", [15e-6, 34e-6])
def test_noise_floor_matches_the_filter_response(sigma):
    rng = np.random.default_rng(7)
    t = np.arange(0, 60, DT)
    noise = rng.normal(0.0, sigma, t.size)
    r = A.smooth_rate(t, noise)
    d = A.segmented_rate(t, noise)
    core = slice(1000, -1000)
    assert np.std(r[core]) == pytest.approx(predicted_noise_rms(sigma), rel=0.08)
    assert np.std(d[core]) == pytest.approx(central_difference_noise_rms(sigma), rel=0.03)
    # the point of it: two orders of magnitude below the sample-to-sample rate
    assert np.std(r[core]) < np.std(d[core]) / 50


def test_gaps_are_never_bridged_and_short_runs_stay_nan():
    t = np.arange(0, 3, DT)
    w = 1e-3 * np.sin(2 * np.pi * 1.55 * t)
    w[1000:1100] = np.nan  # a 100 ms beam interrupt
    keep = np.ones(t.size, bool)
    keep[2000:2050] = False  # a 50 ms hole in the samples
    keep[2500:2550] = False
    tt, ww = t[keep], w[keep]  # the run 2.05–2.5 s is 0.45 s long; 2.55–3 s too
    r = A.smooth_rate(tt, ww)
    assert np.isnan(r[np.isnan(ww)]).all()
    ok = np.isfinite(r)
    true = 1e-3 * 2 * np.pi * 1.55 * np.cos(2 * np.pi * 1.55 * tt)
    assert np.max(np.abs(r[ok] - true[ok])) < 0.15 * 1e-3 * 2 * np.pi * 1.55
    short = A.smooth_rate(t[:50], w[:50])  # 49 ms < 1/bandwidth
    assert np.isnan(short).all()
    with pytest.raises(ValueError):
        A.smooth_rate(t, w, bandwidth_hz=0.0)


# ---------------------------------------------------------------- a bag


C = 0.117
TH0 = math.radians(30.0)
T_MOVE, T_END = 3.0, 13.0
AMP, F_TIP, TAU_ENV = 4e-3, 1.55, 0.3
SIGMA = 15e-6  # tracker noise on the measured ω(L)
T0_NS = 2_000_000_000_000


def static(theta):
    return -C * np.cos(theta)


def tip(t):
    """ω_dyn and its exact rate: at rest until T_MOVE, then a 1.55 Hz ring with a
    smooth (C¹) start, envelope 1 − exp(−s/τ)."""
    s = np.clip(t - T_MOVE, 0, None)
    env = 1 - np.exp(-s / TAU_ENV)
    denv = np.exp(-s / TAU_ENV) / TAU_ENV * (t > T_MOVE)
    ph = 2 * np.pi * F_TIP * s
    w = AMP * env * np.sin(ph)
    wdot = AMP * (denv * np.sin(ph) + env * 2 * np.pi * F_TIP * np.cos(ph))
    return w, wdot


def write_tip_bag(path, truth=True, observer=True, seed=3):
    F64 = TS.types["std_msgs/msg/Float64"]
    rng = np.random.default_rng(seed)
    t = np.arange(0, int(T_END * FS)) / FS
    w_dyn, wdot = tip(t)
    w = static(TH0) + w_dyn
    w_meas = w + rng.normal(0, SIGMA, t.size)
    wr = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    wr.open()
    c = {
        "js": wr.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=TS),
        "td": wr.add_connection("/tip_deflection", "sensor_msgs/msg/JointState", typestore=TS),
        "tgt": wr.add_connection("/target_angle", "std_msgs/msg/Float64", typestore=TS),
    }
    if truth:
        c["gt"] = wr.add_connection("/sim/ground_truth/tip_deflection", "sensor_msgs/msg/JointState", typestore=TS)
    if observer:
        c["est"] = wr.add_connection("/control/estimate", "sensor_msgs/msg/JointState", typestore=TS)

    def put(k, ns, msg):
        write_message(wr, c[k], ns, msg)

    for i in range(t.size):
        ns = T0_NS + i * 1_000_000
        hdr = header(ns)
        if i == int(T_MOVE * FS):
            put("tgt", ns, F64(data=TH0 + 1e-4))  # a move, the arm already inside the band
        put("js", ns, joint_state(hdr, ["theta"], [TH0], [0.0], [1000.0]))
        put("td", ns, joint_state(hdr, ["tip_deflection"], [w_meas[i]]))
        if truth:
            put("gt", ns, joint_state(hdr, ["tip_deflection"], [w[i]], [wdot[i]]))
        if observer and i % 10 == 0:
            # an observer that is exact but for a known 2 mm/s bias once moving
            bias = 2e-3 if t[i] > T_MOVE else 0.0
            put(
                "est", ns, joint_state(hdr, ["theta", "tip_deflection"], [TH0, w[i]], [0.0, wdot[i] + bias], [0.0, 0.0])
            )
    wr.close()
    return t, w_dyn, wdot


def analytic_rmse(t0, t1):
    tt = np.linspace(t0, t1, 2_000_001)
    return math.sqrt(np.trapezoid(tip(tt)[1] ** 2, tt) / (t1 - t0))


@pytest.fixture(scope="module")
def tip_bag(tmp_path_factory):
    p = tmp_path_factory.mktemp("tip") / "ring"
    write_tip_bag(p)
    return p


def test_bag_tip_rate_against_the_known_motion(tip_bag):
    an = A.analyze_bag(tip_bag, static=static)
    m, tr = an.metrics, an.tip_rates
    span = (0.0, T_END - DT)
    # the metrics use the smoothing derivative: the known ring's RMSE (θ constant:
    # raw and dynamic agree); noise adds ~0.07 mm/s in quadrature, nothing more
    assert tr.source == "smooth"
    assert m.tip_rate_rmse_raw == pytest.approx(analytic_rmse(*span), rel=0.01)
    assert m.tip_rate_rmse_dynamic == pytest.approx(analytic_rmse(*span), rel=0.01)
    smooth, diff = tr.row("smooth"), tr.row("difference")
    # noise floor: rest window before the move, 2/bandwidth trimmed at each end
    assert tr.rest_window == pytest.approx((0.2, T_MOVE - 0.2), abs=2e-3)
    assert smooth.rest_rms_raw == pytest.approx(predicted_noise_rms(SIGMA), rel=0.25)
    assert diff.rest_rms_raw == pytest.approx(central_difference_noise_rms(SIGMA), rel=0.1)
    assert smooth.rest_rms_dynamic == pytest.approx(smooth.rest_rms_raw, rel=1e-9)
    # ground truth beside it: exact, so 0 at rest; the estimate's error against it is
    # the noise plus the 1.55 Hz gain loss (≈ 0) plus the edges
    truth = tr.row("truth")
    assert truth.rest_rms_raw == 0.0
    assert truth.rmse_raw == pytest.approx(analytic_rmse(*span), rel=1e-3)
    assert smooth.rms_error_vs_truth < 3 * predicted_noise_rms(SIGMA)
    assert diff.rms_error_vs_truth == pytest.approx(central_difference_noise_rms(SIGMA), rel=0.1)
    # the observer row is read from /control/estimate velocity[1] (100 Hz): its known
    # 2 mm/s bias after the move start is what its error against the truth shows
    obs = tr.row("observer")
    assert obs.rms_error_vs_truth == pytest.approx(2e-3 * math.sqrt((T_END - T_MOVE) / T_END), rel=0.02)
    assert obs.rest_rms_raw < 1e-9


def test_tip_rate_choice_and_absent_sources(tip_bag, tmp_path, capsys):
    truth = A.analyze_bag(tip_bag, static=static, tip_rate="truth")
    assert truth.metrics.tip_rate_rmse_raw == pytest.approx(analytic_rmse(0, T_END - DT), rel=1e-3)
    old = A.analyze_bag(tip_bag, static=static, tip_rate="difference")
    # the sample-to-sample rate carries its 10.6 mm/s of noise in quadrature
    assert old.metrics.tip_rate_rmse_raw == pytest.approx(
        math.hypot(analytic_rmse(0, T_END - DT), central_difference_noise_rms(SIGMA)), rel=0.02
    )
    bare = tmp_path / "bare"
    write_tip_bag(bare, truth=False, observer=False)
    an = A.analyze_bag(bare, static=static)
    assert [r.key for r in an.tip_rates.rows] == ["smooth", "difference"]
    assert A.main([str(bare), "--tip-rate", "observer", "--no-plots"]) == 2
    assert "/control/estimate" in capsys.readouterr().err
    assert A.main([str(bare), "--rate-bandwidth-hz", "0"]) == 2


def test_report_shows_the_estimates_side_by_side(tip_bag, tmp_path, capsys):
    out = tmp_path / "rep"
    assert A.main([str(tip_bag), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ω̇(L) noise floor at rest" in text and "10 Hz" in text
    md = (out / "report.md").read_text()
    assert "## Tip rate ω̇(L)" in md and "**(metrics)**" in md
    for label in (
        "zero-phase low-pass derivative",
        "sample-to-sample difference",
        "/control/estimate",
        "/sim/ground_truth",
        "same low-pass derivative",
    ):
        assert label in md
    assert "tip_rate.png" in md and (out / "tip_rate.png").read_bytes()[:4] == b"\x89PNG"
    j = json.loads((out / "metrics.json").read_text())
    rows = {r["key"]: r for r in j["tip_rates"]["rows"]}
    assert rows["smooth"]["rest_rms_raw"] == pytest.approx(predicted_noise_rms(SIGMA), rel=0.25)
    assert j["tip_rates"]["bandwidth_hz"] == A.DEFAULT_RATE_BANDWIDTH_HZ


def test_rest_window_given_and_absent(tip_bag, tmp_path):
    an = A.analyze_bag(tip_bag, static=static, rest_window=(6.0, 12.0))
    # the ring itself is in that window now: its rms, not the noise
    assert an.tip_rates.row("truth").rest_rms_raw == pytest.approx(analytic_rmse(6.0, 12.0), rel=1e-3)
    no_move = tmp_path / "no_move"
    write_tip_bag(no_move, truth=False, observer=False)
    an = A.analyze_bag(no_move, static=static, t_end=2.5)  # before the target
    assert not an.metrics.moves and math.isnan(an.tip_rates.rest_window[0])
    assert "no rest window" in an.tip_rates.rest_window_note


def test_gaps_in_tip_deflection_are_filled_from_the_tracker(tmp_path):
    """Samples missing from /tip_deflection (the bridge had no θ in time) but in
    /tip_position: ω from the tracker with the bag's θ, so the run is not cut."""
    PS, P = TS.types["geometry_msgs/msg/PointStamped"], TS.types["geometry_msgs/msg/Point"]
    path = tmp_path / "holes"
    t = np.arange(0, 4000) / FS
    th = TH0 + 0.05 * t  # moving: the fill must use θ of the same instant
    w_dyn = 3e-3 * np.sin(2 * np.pi * F_TIP * t)
    w = static(th) + w_dyn
    wr = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    wr.open()
    cj = wr.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=TS)
    ct = wr.add_connection("/tip_deflection", "sensor_msgs/msg/JointState", typestore=TS)
    cp = wr.add_connection("/tip_position", "geometry_msgs/msg/PointStamped", typestore=TS)
    holes = np.zeros(t.size, bool)
    for start in range(300, 3800, 400):
        holes[start : start + 40] = True  # 40 ms holes: longer than the 20 ms gap limit
    for i in range(t.size):
        ns = T0_NS + i * 1_000_000
        hdr = header(ns, "base_link")
        write_message(wr, cj, ns, joint_state(hdr, ["theta"], [th[i]], [0.05], [0.0]))
        if not holes[i]:
            write_message(wr, ct, ns, joint_state(hdr, ["tip_deflection"], [w[i]]))
        x = 4.5 * math.cos(th[i]) - w[i] * math.sin(th[i])  # base_link (REP-103): the arm in x-z, z up
        z = 4.5 * math.sin(th[i]) + w[i] * math.cos(th[i])
        write_message(wr, cp, ns, PS(header=hdr, point=P(x=x, y=0.0, z=z)))
    wr.close()
    an = A.analyze_bag(path, static=static)
    assert an.data.w_source.startswith("/tip_deflection (gaps filled")
    assert any(f"{int(holes.sum())} ω(L) samples" in n for n in an.missing)
    assert np.isfinite(an.data.w).all()
    assert np.max(np.abs(an.data.w - w)) < 1e-9
    rate = an.data.rates["smooth"]
    true = C * np.sin(th) * 0.05 + 3e-3 * 2 * np.pi * F_TIP * np.cos(2 * np.pi * F_TIP * t)
    interior = slice(300, -300)
    assert np.max(np.abs(rate[interior] - true[interior])) < 1e-4
