"""Tests of omnirobot.analysis.metrics (docs/conventions.md §5)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from omnirobot.analysis.metrics import (
    AMPLITUDE_FLOOR,
    COVERAGE_FULL,
    ZERO_AMPLITUDE_NOTE,
    chattering_index,
    compute_metrics,
    control_energy,
    error_integrals,
    error_transient,
    reaching_time,
    step_info,
    tracking_indicators,
)

try:  # python-control (the test extra) is the reference of the step_info tests only
    import control
except ImportError:
    control = None
#: the tests that compare with python-control; every other test runs without it
needs_control = pytest.mark.skipif(control is None, reason="python-control not installed")

STEP_KEYS = (
    "RiseTime",
    "SettlingTime",
    "SettlingMin",
    "SettlingMax",
    "Overshoot",
    "Undershoot",
    "Peak",
    "PeakTime",
    "SteadyStateValue",
)

# --------------------------------------------------------------------------
# closed-form step responses
# --------------------------------------------------------------------------

ZETA, WN = 0.3, 2.0
WD = WN * math.sqrt(1 - ZETA**2)
T_STEP = np.linspace(0.0, 15.0, 3001)  # dt = 5 ms
DT_STEP = T_STEP[1] - T_STEP[0]


def underdamped(t: np.ndarray) -> np.ndarray:
    """Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), zeta < 1."""
    return 1.0 - np.exp(-ZETA * WN * t) / math.sqrt(1 - ZETA**2) * np.sin(WD * t + math.acos(ZETA))


def overdamped(t: np.ndarray) -> np.ndarray:
    """Unit step response of 3 / ((s + 1)(s + 3))."""
    return 1.0 - (3.0 * np.exp(-t) - np.exp(-3.0 * t)) / 2.0


def _reference_step_info(y, t, **kw):
    with np.errstate(divide="ignore", invalid="ignore"):
        return control.step_info(y, T=t, **kw)


def _assert_same_step_info(mine: dict, ref: dict) -> None:
    assert set(mine) == set(ref) == set(STEP_KEYS)
    for key in STEP_KEYS:
        assert isinstance(mine[key], float), key
        # Same algorithm on the same samples: times are grid values picked by
        # index, so they must agree exactly; the other figures are the same
        # handful of float operations, so rtol=1e-12 only absorbs possible
        # reassociation (a few ulps), while any index off by one or a wrong
        # reference level changes them by far more.  NaN/inf must match too.
        np.testing.assert_allclose(mine[key], ref[key], rtol=1e-12, atol=0, err_msg=key)


rng = np.random.default_rng(12345)
NOISE = 0.01 * rng.standard_normal(T_STEP.size)

STEP_CASES = {
    "underdamped": (underdamped(T_STEP), {}),
    "overdamped": (overdamped(T_STEP), {}),
    "y0_nonzero": (0.4 + 1.1 * underdamped(T_STEP), {}),
    "negative_step": (-2.0 * underdamped(T_STEP), {}),
    "negative_overdamped_from_y0": (0.5 - 3.0 * overdamped(T_STEP), {}),
    "noisy": (underdamped(T_STEP) + NOISE, {}),
    "yfinal_given": (underdamped(T_STEP[:1200]), {"yfinal": 1.0}),
    "yfinal_given_off": (underdamped(T_STEP), {"yfinal": 0.97}),
    "yfinal_equals_y0": (1.0 + 0.5 * T_STEP * np.exp(-T_STEP), {"yfinal": 1.0}),
    "yfinal_zero_means_last_sample": (overdamped(T_STEP), {"yfinal": 0.0}),
    "never_settles": (1.0 + 0.5 * np.sin(T_STEP), {"yfinal": 1.0}),
    "thresholds": (
        underdamped(T_STEP),
        {"SettlingTimeThreshold": 0.05, "RiseTimeLimits": (0.05, 0.95)},
    ),
}


@needs_control
@pytest.mark.parametrize("case", sorted(STEP_CASES))
def test_step_info_matches_python_control(case: str) -> None:
    y, kw = STEP_CASES[case]
    t = T_STEP[: y.size]
    mine = step_info(
        y,
        t,
        yfinal=kw.get("yfinal"),
        settling_threshold=kw.get("SettlingTimeThreshold", 0.02),
        rise_time_limits=kw.get("RiseTimeLimits", (0.1, 0.9)),
    )
    _assert_same_step_info(mine, _reference_step_info(y, t, **kw))


@needs_control
def test_step_info_final_value_zero_matches_python_control() -> None:
    # y_inf = 0 (last sample exactly zero): divisions by y_inf in control.
    y = T_STEP * np.exp(-T_STEP)
    y[-1] = 0.0
    mine = step_info(y, T_STEP)
    _assert_same_step_info(mine, _reference_step_info(y, T_STEP))
    assert mine["RiseTime"] == 0.0 and mine["Overshoot"] == 0.0


@needs_control
def test_step_info_nan_final_value_matches_python_control() -> None:
    y = overdamped(T_STEP)
    y[-1] = np.nan
    mine = step_info(y, T_STEP)
    _assert_same_step_info(mine, _reference_step_info(y, T_STEP))
    assert mine["Peak"] == math.inf and math.isnan(mine["RiseTime"])


def test_step_info_underdamped_against_closed_form() -> None:
    """Independent of python-control: classic second-order formulas."""
    info = step_info(underdamped(T_STEP), T_STEP, yfinal=1.0)
    os_exact = 100.0 * math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))
    tp_exact = math.pi / WD
    # The sampled peak misses the true one by at most dt/2 in time, i.e. by
    # |y''| (dt/2)^2 / 2 <= wn^2 (2.5 ms)^2 / 2 ~ 1.3e-5 in y = 1.3e-3 %.
    assert info["Overshoot"] == pytest.approx(os_exact, abs=2e-3)
    assert abs(info["PeakTime"] - tp_exact) <= DT_STEP / 2 + 1e-12
    assert info["Peak"] == pytest.approx(1 + os_exact / 100, abs=2e-5)
    assert info["Undershoot"] == 0.0
    assert info["SteadyStateValue"] == 1.0
    # 2 % settling: the envelope bound exp(-zeta wn t)/sqrt(1-zeta^2) = 0.02
    # is an upper bound on the true settling time, and the last envelope
    # touch before it is at most half an oscillation period earlier.
    t_env = math.log(1 / (0.02 * math.sqrt(1 - ZETA**2))) / (ZETA * WN)
    assert t_env - math.pi / WD <= info["SettlingTime"] <= t_env + DT_STEP


def test_step_info_negative_step_is_mirror_image() -> None:
    pos = step_info(underdamped(T_STEP), T_STEP)
    neg = step_info(-underdamped(T_STEP), T_STEP)
    for key in ("RiseTime", "SettlingTime", "Overshoot", "Undershoot", "Peak", "PeakTime"):
        assert neg[key] == pytest.approx(pos[key], rel=1e-12), key
    assert neg["SettlingMin"] == pytest.approx(-pos["SettlingMax"], rel=1e-12)
    assert neg["SteadyStateValue"] == pytest.approx(-pos["SteadyStateValue"], rel=1e-12)


def test_step_info_unreached_rise_level_is_nan() -> None:
    # python-control raises IndexError here; we return NaN instead.
    y = 0.5 * overdamped(T_STEP)
    info = step_info(y, T_STEP, yfinal=1.0)
    assert math.isnan(info["RiseTime"])
    assert math.isnan(info["SettlingMin"]) and math.isnan(info["SettlingMax"])
    assert math.isnan(info["SettlingTime"])  # last sample is 50 % off


@needs_control
def test_python_control_raises_where_step_info_returns_nan() -> None:
    # the deliberate difference of step_info (its Notes): python-control raises here
    with pytest.raises(IndexError):
        control.step_info(0.5 * overdamped(T_STEP), T=T_STEP, yfinal=1.0)


# --------------------------------------------------------------------------
# error_transient
# --------------------------------------------------------------------------


@pytest.mark.parametrize("e0", [0.8, -0.3])
def test_error_transient_exponential(e0: float) -> None:
    tau = 0.7
    t = np.linspace(0.0, 10.0, 10001)
    dt = t[1] - t[0]
    tr = error_transient(t, e0 * np.exp(-t / tau))
    assert tr["overshoot_pct"] == 0.0
    # |e| < 2 % |e0| from t = tau ln 50 on; the first sample at or after it
    # (strict inequality, so possibly one more sample when exactly on it).
    t_set = tau * math.log(50.0)
    assert t_set <= tr["settling_time"] <= t_set + dt + 1e-12
    # 90 % -> 10 % of e0: tau ln(1/0.9) -> tau ln 10; each end is quantised
    # to the grid by less than one dt.
    assert tr["rise_time"] == pytest.approx(tau * math.log(9.0), abs=dt + 1e-12)


@pytest.mark.parametrize("e0", [1.0, -2.5])
def test_error_transient_underdamped_overshoot(e0: float) -> None:
    e = e0 * (1.0 - underdamped(T_STEP))  # e goes from e0 through zero to 0
    tr = error_transient(T_STEP, e)
    os_exact = 100.0 * math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))
    # same sampling argument as in test_step_info_underdamped_against_closed_form
    assert tr["overshoot_pct"] == pytest.approx(os_exact, abs=2e-3)
    assert abs(tr["peak_time"] - math.pi / WD) <= DT_STEP / 2 + 1e-12
    # it must be exactly step_info of the normalised signal
    info = step_info(1.0 - e / e0, T_STEP, yfinal=1.0)
    assert tr["settling_time"] == info["SettlingTime"]
    assert tr["rise_time"] == info["RiseTime"]


def test_error_transient_zero_initial_error_and_not_settled() -> None:
    t = np.linspace(0.0, 5.0, 501)
    assert error_transient(t, np.sin(t)) == {
        "overshoot_pct": None,
        "settling_time": None,
        "rise_time": None,
        "peak_time": None,
    }
    tr = error_transient(t, 1.0 + 0.0 * t)  # constant error: never decays
    assert tr["settling_time"] is None and tr["rise_time"] is None
    assert tr["overshoot_pct"] == 0.0


# --------------------------------------------------------------------------
# tracking_indicators
# --------------------------------------------------------------------------


def test_t_ss_and_e_ss_exponential_error() -> None:
    t = np.linspace(0.0, 10.0, 10001)
    dt = 1e-3
    y_ref = np.sin(2 * np.pi * t / 5.0)
    amp = 0.5 * (y_ref.max() - y_ref.min())
    e0, tau = 0.5, 0.7
    ind = tracking_indicators(t, y_ref + e0 * np.exp(-t / tau), y_ref)
    assert ind["amplitude"] == amp
    assert ind["note"] is None
    # e is monotone: |e| <= 0.02 A exactly from t* = tau ln(e0 / (0.02 A)) on,
    # so t_ss is the first grid point at or after t* (t* ~ 2.2532 is not
    # within rounding of a grid point).
    t_star = tau * math.log(e0 / (0.02 * amp))
    assert t_star <= ind["t_ss"] < t_star + dt
    # e_ss: mean of e0 exp(-t_k / tau) over t_k = 9 + i dt, i = 0..1000, a
    # geometric series; rtol 1e-9 covers only the rounding of the linspace grid.
    r = math.exp(-dt / tau)
    mean = e0 * math.exp(-9.0 / tau) * (1 - r**1001) / (1001 * (1 - r))
    assert ind["e_ss"] == pytest.approx(mean, rel=1e-9)


def test_pot_known_overshoot() -> None:
    t = np.linspace(0.0, 2 * np.pi, 4001)  # contains pi/2 and 3 pi/2
    y_ref = np.sin(t)
    # 10 % larger than the reference: beyond its max by 0.1 A
    # (rel 1e-12: A and max y_ref are 1 up to rounding of sin on the grid)
    assert tracking_indicators(t, 1.1 * y_ref, y_ref)["POT"] == pytest.approx(10.0, rel=1e-12)
    # shifted down by 0.25: beyond the reference's min by 0.25 A, inside the max
    assert tracking_indicators(t, y_ref - 0.25, y_ref)["POT"] == pytest.approx(25.0, rel=1e-12)
    # a local bump of 0.3 at the reference's maximum, amplitude 2
    bump = 0.3 * np.exp(-(((t - np.pi / 2) / 0.1) ** 2))
    ind = tracking_indicators(t, 2 * y_ref + bump, 2 * y_ref)
    assert ind["amplitude"] == pytest.approx(2.0, rel=1e-12)
    assert ind["POT"] == pytest.approx(15.0, rel=1e-9)
    # smaller than the reference: never goes beyond it
    assert tracking_indicators(t, 0.5 * y_ref, y_ref)["POT"] == 0.0


def test_t_ss_discrete_cases() -> None:
    t = np.linspace(0.0, 1.0, 11)
    y_ref = np.where(np.arange(11) % 2 == 0, -1.0, 1.0)  # A = 1 exactly
    # dyadic values, so that y_ref + e - y_ref is exact and |e| == band is tested
    b = 2.0**-5
    e = np.array([0.5, 0.25, 0.125, b / 2, 0.0, -b, b, 0.0, 0.0, 0.0, 0.0])
    # last sample outside the band is index 2; |e| == band * A counts as inside
    assert tracking_indicators(t, y_ref + e, y_ref, band=b)["t_ss"] == t[3]
    # inside the band everywhere -> t[0]
    assert tracking_indicators(t, y_ref + 0.01, y_ref)["t_ss"] == t[0]
    assert tracking_indicators(t, y_ref + b, y_ref, band=b)["t_ss"] == t[0]
    # never settles: constant offset, or only the last sample outside
    assert tracking_indicators(t, y_ref + 0.1, y_ref)["t_ss"] is None
    e_last = np.zeros(11)
    e_last[-1] = 0.05
    assert tracking_indicators(t, y_ref + e_last, y_ref)["t_ss"] is None
    # a wider band: only e[0] = 0.5 is outside 0.25 (e[1] = 0.25 is on the edge)
    assert tracking_indicators(t, y_ref + e, y_ref, band=0.25)["t_ss"] == t[1]


def test_e_ss_window_includes_boundary_sample() -> None:
    # t = 0, 1, ..., 10: the last 10 % is t in [9, 10], two samples
    t = np.linspace(0.0, 10.0, 11)
    y_ref = np.sin(t)
    e = np.zeros(11)
    e[-2:] = [1.0, -3.0]
    assert tracking_indicators(t, y_ref + e, y_ref)["e_ss"] == pytest.approx(2.0, rel=1e-15)
    # here t[9] = 2.6999999999999997 < 3 - 0.1 * 3 = 2.7 in floating point;
    # the boundary sample must still be included
    t3 = np.linspace(0.0, 3.0, 11)
    assert tracking_indicators(t3, y_ref + e, y_ref)["e_ss"] == pytest.approx(2.0, rel=1e-15)
    # ss_fraction = 0.5: samples 5..10
    assert tracking_indicators(t, y_ref + e, y_ref, ss_fraction=0.5)["e_ss"] == pytest.approx(
        4.0 / 6.0, rel=1e-15
    )


def test_zero_amplitude_reference() -> None:
    t = np.linspace(0.0, 5.0, 501)
    y_ref = np.full(t.size, 0.3)
    y = 0.3 + 0.1 * np.exp(-t)
    ind = tracking_indicators(t, y, y_ref)
    assert ind["amplitude"] == 0.0
    assert ind["POT"] is None and ind["t_ss"] is None
    assert ind["note"] == ZERO_AMPLITUDE_NOTE
    tail = t >= 4.5 - 1e-12
    assert ind["e_ss"] == pytest.approx(np.mean(0.1 * np.exp(-t[tail])), rel=1e-12)


def test_amplitude_below_the_floor_has_no_pot() -> None:
    """A reference of 1e-300 m used to give POT 4e298 %: below AMPLITUDE_FLOOR the
    amplitude is treated as zero (with its value in the note); just above, POT is the
    formula's."""
    t = np.linspace(0.0, 2 * np.pi, 629)
    for scale, defined in ((1e-300, False), (0.5 * AMPLITUDE_FLOOR, False), (2e-9, True)):
        y_ref = scale * np.sin(t)
        y = y_ref + 1e-10
        ind = tracking_indicators(t, y, y_ref)
        if defined:
            assert ind["note"] is None
            amp = 0.5 * (y_ref.max() - y_ref.min())
            assert ind["POT"] == pytest.approx(100 * 1e-10 / amp, rel=1e-9)  # round-off
        else:
            assert ind["POT"] is None and ind["t_ss"] is None
            assert "is below 1e-09: POT and t_ss undefined" in ind["note"]
            assert ind["e_ss"] == pytest.approx(1e-10, rel=1e-6)  # e_ss stays given


def test_run_covering_part_of_the_reference_is_scaled_by_all_of_it() -> None:
    """POT and t_ss are scaled by the run's amplitude when the run covers the
    reference's own amplitude (COVERAGE_FULL of it: the paper's rule), else by the
    reference's own amplitude, so a short run's POT is a fraction of the whole curve."""
    t = np.linspace(0.0, 1.0, 1001)
    full = 1.0
    for cover in (0.4, COVERAGE_FULL * 0.9999, COVERAGE_FULL, 1.0):
        y_ref = cover * full * (2 * t - 1)  # half-range = cover * full
        y = y_ref + 0.01 * (t > 0.5)  # beyond the top by 0.01 from t = 0.5 on
        ind = tracking_indicators(t, y, y_ref, full_amplitude=full)
        plain = tracking_indicators(t, y, y_ref)  # no full amplitude known: the run's
        assert plain["amplitude"] == pytest.approx(cover, rel=1e-12)
        scale = full if cover < COVERAGE_FULL else plain["amplitude"]
        assert ind["amplitude"] == scale and ind["note"] is None
        assert ind["POT"] == pytest.approx(100 * 0.01 / scale, rel=1e-9)  # round-off
        # the band is 2 % of that amplitude: 0.01 is outside it for A < 0.5, inside for 1
        assert (ind["t_ss"] is None) == (0.02 * scale < 0.01)
        assert ind["e_ss"] == plain["e_ss"]
    # NaN (an unbounded axis, e.g. a turning heading): the run's amplitude
    assert tracking_indicators(t, y, y_ref, full_amplitude=math.nan) == plain


def test_reference_amplitudes_closed_forms() -> None:
    """Reference.amplitudes: half the range over the whole course, against the curves'
    closed forms (circle: A, A; eight: A, A/2; astroid: A, A), a step's half-jump and a
    heading's own amplitude; the run of one full period covers all of it."""
    from omnirobot.plant.references import CurveReference, Heading, StepReference

    for curve, expected in (("circle", (2.0, 2.0)), ("eight", (2.0, 1.0)), ("astroid", (2.0, 2.0))):
        ref = CurveReference(curve, amplitude=2.0, omega=0.7, phase=0.3)
        amp = ref.amplitudes()
        # the sampled extremes: 4096 points per period put them within (pi/2048)^2 / 2
        # of the peak, relative, for these curves (cos near its maximum)
        assert amp[:2] == pytest.approx(expected, rel=2e-6)
        assert amp[2] == 0.0
    swing = CurveReference("circle", heading=Heading("sinusoid", amplitude=0.4))
    assert swing.amplitudes()[2] == 0.4
    assert math.isnan(CurveReference("circle", heading=Heading("ramp", rate=0.1)).amplitudes()[2])
    step = StepReference(target=(1.0, -3.0, 0.5), start=(0.0, 1.0, 0.5))
    assert step.amplitudes().tolist() == [0.5, 2.0, 0.0]


def test_short_run_pot_is_relative_to_the_whole_curve() -> None:
    """0.1 s of the circle (period 2 pi s) used to give POT 4e4 % on x (scaled by the
    0.25 % of the range it covers); it is now scaled by the circle's amplitude, 1 m.
    The paper's 10 s runs cover the curves, so they keep the run's own amplitude."""
    from omnirobot.experiments.config import run_config, validate_config

    res = run_config(validate_config({"simulation": {"duration": 0.1}}))
    short = res.metrics()
    for axis, j in (("x", 0), ("y", 1)):
        assert short[axis]["amplitude"] == pytest.approx(1.0, rel=1e-6)  # the sampling
        beyond = max(0.0, res.q[:, j].max() - res.q_ref[:, j].max())
        beyond = max(beyond, res.q_ref[:, j].min() - res.q[:, j].min())
        assert short[axis]["POT"] == pytest.approx(100 * beyond / short[axis]["amplitude"])
        assert short[axis]["POT"] < 100
    for curve in ("circle", "rose", "astroid", "eight"):
        res = run_config(validate_config({"reference": {"type": curve}}))
        m = res.metrics()
        for j, axis in enumerate(("x", "y")):
            own = 0.5 * np.ptp(res.q_ref[:, j])
            # 10 s is more than one period (2 pi s): the run's own extremes are the
            # curve's to within the sampling of 1 ms near a peak, (1e-3)^2 / 2 relative
            assert own == pytest.approx(res.reference_amplitude[j], rel=1e-5)
            assert m[axis]["amplitude"] == own  # the paper's rule, to the bit


# --------------------------------------------------------------------------
# error integrals
# --------------------------------------------------------------------------


def _trap_bound(length: float, h: float, max_f2: float) -> float:
    """Composite trapezoid error bound (b - a) h^2 max|f''| / 12."""
    return length * h**2 * max_f2 / 12.0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_integrals_exponential(sign: float) -> None:
    T, n = 5.0, 5001
    t = np.linspace(0.0, T, n)
    h = T / (n - 1)
    out = error_integrals(t, sign * np.exp(-t))
    # f = e^-t: |f''| <= 1;  f = e^-2t: |f''| <= 4;  f = t e^-t: |f''| = |t-2| e^-t <= 2
    assert out["iae"] == pytest.approx(1 - math.exp(-T), abs=_trap_bound(T, h, 1.0))
    ise = (1 - math.exp(-2 * T)) / 2
    assert out["ise"] == pytest.approx(ise, abs=_trap_bound(T, h, 4.0))
    itae = 1 - (1 + T) * math.exp(-T)
    assert out["itae"] == pytest.approx(itae, abs=_trap_bound(T, h, 2.0))
    # rmse = sqrt(ISE / T); d rmse = d ISE / (2 T rmse)
    rmse = math.sqrt(ise / T)
    assert out["rmse"] == pytest.approx(rmse, abs=_trap_bound(T, h, 4.0) / (2 * T * rmse))
    assert out["max_abs_error"] == 1.0


def test_integrals_sign_change_and_time_origin() -> None:
    # e = sin(t) on [t0, t0 + 2 pi] with t measured from t0 = 3 in ITAE
    n = 2001  # odd: the zero crossing at t0 + pi is a grid point
    t0 = 3.0
    tau = np.linspace(0.0, 2 * np.pi, n)
    h = tau[1] - tau[0]
    out = error_integrals(t0 + tau, np.sin(tau))
    L = 2 * np.pi
    # |sin| is smooth on each half (the kink sits on a grid point): |f''| <= 1
    assert out["iae"] == pytest.approx(4.0, abs=_trap_bound(L, h, 1.0))
    assert out["ise"] == pytest.approx(np.pi, abs=_trap_bound(L, h, 4.0))  # (sin^2)'' = 2cos 2t
    # int_0^{2pi} t |sin t| dt = pi + 3 pi; |(t sin t)''| <= 2 + 2 pi.  Using the
    # absolute time t0 + tau would add t0 * 4 = 12: far outside the bound.
    assert out["itae"] == pytest.approx(4 * np.pi, abs=_trap_bound(L, h, 2 + L))
    assert out["rmse"] == pytest.approx(math.sqrt(0.5), abs=1e-6)
    # (abs 1e-6: the ISE bound above is ~2e-6, divided by 2 T rmse ~ 8.9)


# --------------------------------------------------------------------------
# control input, sliding variable
# --------------------------------------------------------------------------


def test_control_energy() -> None:
    t = np.linspace(0.0, 3.0, 7)
    u = np.tile([1.0, -2.0], (7, 1))
    assert control_energy(t, u) == pytest.approx(15.0, rel=1e-14)  # (1 + 4) * 3
    # u = t on [0, 1]: trapezoid rule on t^2 overestimates by exactly h^2 / 6
    # (error (b - a) h^2 f'' / 12 with f'' = 2 constant), so compare tightly.
    t = np.linspace(0.0, 1.0, 101)
    h = 0.01
    assert control_energy(t, t) == pytest.approx(1 / 3 + h**2 / 6, rel=1e-12)
    assert control_energy(t, t[:, None]) == control_energy(t, t)


def test_overflowing_integrals_are_inf_without_warnings() -> None:
    """Finite samples whose squares exceed float64 give inf, silently (no NumPy
    RuntimeWarning reaches a command's output), and NumPy's error state is restored."""
    import warnings

    t = np.linspace(0.0, 1.0, 5)
    big = np.full(5, 1e200)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert error_integrals(t, big)["ise"] == math.inf
        assert control_energy(t, big) == math.inf
        assert error_integrals(t, big)["iae"] == pytest.approx(1e200, rel=1e-12)
    assert np.geterr()["over"] == "warn"


def test_chattering_index() -> None:
    n = 101
    t = np.linspace(0.0, 2.0, n)  # dt = 0.02, duration 2
    ramp = 3.0 * t  # total variation 6 over 2 s
    switching = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)  # jumps of 2 every sample
    ci = chattering_index(t, np.column_stack([ramp, switching, np.zeros(n)]))
    assert isinstance(ci, np.ndarray) and ci.shape == (3,)
    # rel 1e-12: sums of 100 exactly representable jumps / rounded grid length
    np.testing.assert_allclose(ci, [3.0, 2.0 / 0.02, 0.0], rtol=1e-12)
    # a decreasing ramp has the same variation
    assert chattering_index(t, -ramp)[0] == pytest.approx(3.0, rel=1e-12)


def test_reaching_time() -> None:
    t = np.linspace(0.0, 2.0, 21)  # step 0.1
    assert reaching_time(t, 1.05 - t) == t[11]  # first sample below zero: 1.1
    assert reaching_time(t, -(1.05 - t)) == t[11]  # from below
    assert reaching_time(t, t) == t[0]  # starts on the surface
    assert reaching_time(t, 1.0 + t) is None  # never
    s = np.full(21, 2.0)
    s[5] = 0.0  # touches zero without changing sign
    assert reaching_time(t, s) == t[5]
    s = np.full(21, 2.0)
    s[3] = np.nan  # a NaN sample is not a crossing
    assert reaching_time(t, s) is None


# --------------------------------------------------------------------------
# compute_metrics
# --------------------------------------------------------------------------


def _run(n: int = 1001):
    t = np.linspace(0.0, 10.0, n)
    q_ref = np.column_stack([np.sin(t), np.cos(t), np.full(n, 0.5)])
    q = q_ref + np.column_stack([0.2 * np.exp(-t), -0.1 * np.exp(-2 * t), 0.05 * np.exp(-t)])
    q[:, 0] -= 0.2 * np.exp(-t[0])  # e_x(0) = 0: no transient to measure on x
    u = np.column_stack([np.sin(3 * t), np.sign(np.sin(20 * t)), t, -t, 0 * t])
    s = np.column_stack([1.0 - t, np.exp(-t), -0.5 + 0.1 * t])
    return t, q, q_ref, u, s


def _assert_plain(obj) -> None:
    """Only dict/list/str/None/float (exactly float: np.float64 subclasses it)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            assert type(k) is str
            _assert_plain(v)
    elif isinstance(obj, list):
        for v in obj:
            _assert_plain(v)
    else:
        assert obj is None or type(obj) in (float, str), type(obj)


def test_compute_metrics_json_ready() -> None:
    t, q, q_ref, u, s = _run()
    m = compute_metrics(t, q, q_ref, u=u, s=s)
    json.dumps(m, allow_nan=False)
    _assert_plain(m)
    assert set(m) == {"x", "y", "phi", "control"}
    for axis in ("x", "y", "phi"):
        for key in (
            "POT",
            "e_ss",
            "t_ss",
            "amplitude",
            "rmse",
            "iae",
            "ise",
            "itae",
            "max_abs_error",
            "transient_overshoot_pct",
            "transient_settling_time",
            "transient_rise_time",
            "transient_peak_time",
            "reaching_time",
        ):
            assert key in m[axis], (axis, key)
    # consistent with the building blocks
    ind = tracking_indicators(t, q[:, 1], q_ref[:, 1])
    assert m["y"]["POT"] == ind["POT"] and m["y"]["t_ss"] == ind["t_ss"]
    assert m["y"]["e_ss"] == ind["e_ss"]
    assert m["y"]["iae"] == error_integrals(t, q[:, 1] - q_ref[:, 1])["iae"]
    # constant heading reference
    assert m["phi"]["POT"] is None and m["phi"]["t_ss"] is None
    assert m["phi"]["note"] == ZERO_AMPLITUDE_NOTE and m["phi"]["e_ss"] > 0
    # e_x(0) == 0: transient figures undefined
    assert m["x"]["transient_settling_time"] is None
    assert m["y"]["transient_overshoot_pct"] == 0.0
    # reaching times from the columns of s
    assert m["x"]["reaching_time"] == pytest.approx(1.0, abs=0.011)
    assert m["y"]["reaching_time"] is None
    assert m["phi"]["reaching_time"] == pytest.approx(5.0, abs=0.011)
    c = m["control"]
    assert len(c["chattering_index"]) == len(c["max_abs"]) == len(c["rms"]) == 5
    assert c["energy"] == pytest.approx(control_energy(t, u), rel=1e-12)
    assert c["max_abs"][2] == 10.0 and c["max_abs"][4] == 0.0
    # rms of u = t on [0, 10]: sqrt(100 / 3) (trapezoid error ~ h^2/6 / 10, tiny)
    assert c["rms"][2] == pytest.approx(math.sqrt(100 / 3), rel=1e-5)
    assert c["chattering_index"][2] == pytest.approx(1.0, rel=1e-12)


def test_compute_metrics_optional_parts_and_axes() -> None:
    t, q, q_ref, _, _ = _run()
    m = compute_metrics(t, q, q_ref)
    assert "control" not in m and "reaching_time" not in m["x"]
    m2 = compute_metrics(t, q[:, :2], q_ref[:, :2], axes=("a", "b"))
    assert set(m2) == {"a", "b"}
    json.dumps(m2, allow_nan=False)


def test_compute_metrics_non_finite_becomes_none() -> None:
    t, q, q_ref, _, _ = _run()
    q[-1, 1] = np.nan
    m = compute_metrics(t, q, q_ref)
    json.dumps(m, allow_nan=False)
    assert m["y"]["iae"] is None and m["y"]["t_ss"] is None


# --------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------


def test_validation_errors() -> None:
    t, q, q_ref, u, s = _run(11)
    with pytest.raises(ValueError, match="t must be strictly increasing"):
        compute_metrics(t[::-1], q, q_ref)
    t_dup = t.copy()
    t_dup[3] = t_dup[2]
    with pytest.raises(ValueError, match="t must be strictly increasing"):
        compute_metrics(t_dup, q, q_ref)
    with pytest.raises(ValueError, match="t must be a 1-D"):
        compute_metrics(t[:, None], q, q_ref)
    with pytest.raises(ValueError, match="t must have at least 2 samples"):
        compute_metrics(t[:1], q[:1], q_ref[:1])
    with pytest.raises(ValueError, match="t must contain only finite"):
        compute_metrics(np.r_[t[:-1], np.inf], q, q_ref)
    with pytest.raises(ValueError, match=r"q must have shape \(11, 3\)"):
        compute_metrics(t, q[:, :2], q_ref)
    with pytest.raises(ValueError, match="q_ref must have shape"):
        compute_metrics(t, q, q_ref[:-1])
    with pytest.raises(ValueError, match="u must have shape"):
        compute_metrics(t, q, q_ref, u=u[:-1])
    with pytest.raises(ValueError, match="s must have shape"):
        compute_metrics(t, q, q_ref, s=s[:, :2])
    with pytest.raises(ValueError, match="axes"):
        compute_metrics(t, q, q_ref, axes=("x", "x", "phi"))
    with pytest.raises(ValueError, match="band"):
        compute_metrics(t, q, q_ref, band=0.0)
    with pytest.raises(ValueError, match="ss_fraction"):
        compute_metrics(t, q, q_ref, ss_fraction=1.5)
    with pytest.raises(ValueError, match="y must have shape"):
        step_info(np.ones(5), t)
    with pytest.raises(ValueError, match="e must have shape"):
        error_integrals(t, np.ones((11, 2)))
    with pytest.raises(ValueError, match="y_ref must have shape"):
        tracking_indicators(t, q[:, 0], q_ref[:-1, 0])
    with pytest.raises(ValueError, match="s must have shape"):
        reaching_time(t, s)
    with pytest.raises(ValueError, match="u must have shape"):
        chattering_index(t, u[:5])
    with pytest.raises(ValueError, match="settling_threshold"):
        step_info(q[:, 0], t, settling_threshold=-1.0)
