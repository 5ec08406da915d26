"""Controllers that know their limits (docs/controllers.md §7): the anti-windup of the
adaptive states, the projection of the RBF weights and the saturation-aware switching
gain, each checked against the rule of the docs rebuilt here from the recorded signals
(measurement, reference, S, z, u_cmd) with NumPy: activations with ``np.exp``, the
input solve with ``np.linalg.solve(B_w, .)`` of the nominal model, the update law and
the fit factor written out vectorised.  Then: options that never act leave a run
unchanged to the bit, both engines agree to the bit with every option on, and bad
settings are one-line errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from typer.testing import CliRunner

import omnirobot as o
from omnirobot.cli.app import app
from omnirobot.control.asmc_rbf import default_centres
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import validate_config
from omnirobot.plant.omni import RobotParams

EPS = np.finfo(float).eps
_X = np.linspace(-20.0, 20.0, 4001)
LIBM_EXACT = np.array_equal(np.sin(_X), [math.sin(v) for v in _X]) and np.array_equal(
    np.cos(_X), [math.cos(v) for v in _X]
)

TRUE = RobotParams()
LIGHT = TRUE.scaled(M=-0.3, Iv=-0.3, c=-0.5)  # the controller's model: 30 % light, c halved
HEADING = o.Heading("sinusoid", amplitude=0.5, omega=2.0)  # a wobbling heading
CIRCLE = o.make_reference("circle", heading=HEADING)
NOISE = o.MeasurementNoise(1e-3, 1e-3)
GAMMA = (10.0, 10.0, 10.0)  # the defaults (RBFConfig)
WIDTH = 10.0
K = np.array([25.0, 25.0, 58.0])
ETA = np.array([20.0, 20.0, 20.0])


def _run(ctrl, plant=None, T=1.5, reference=CIRCLE, engine="compiled"):
    """From rest at the origin: a 1 m reaching phase, then tracking."""
    plant = o.OmniRobot(TRUE) if plant is None else plant
    return o.simulate(plant, ctrl, reference, duration=T, noise=NOISE, seed=5, engine=engine)


def _asmc(**kw):
    return o.AdaptiveRBFSlidingModeController(model=o.OmniRobot(LIGHT), **kw)


def _solve(model, q, v):
    """``B_w(q)^-1 v`` row by row with a general linear solve (not the closed form)."""
    return np.linalg.solve(model.B_w(q), v[..., None])[..., 0]


def _plain_rates(res):
    """The structured update law of docs/controllers.md §3.4 (prior zero, no leakage,
    no dead zone) at rows 0..N-1, from the recorded measurement, reference and S."""
    qm, qdm = res.q_meas[:-1], res.qd_meas[:-1]
    r, dr, ddr = res.q_ref[:-1], res.qd_ref[:-1], res.qdd_ref[:-1]
    x = np.stack([qm - r, qdm - dr, r, dr, ddr], axis=-1)  # (N, 3, 5): eq. (17) per net
    c = default_centres(5, 5, 1.0)  # (5 units, 5 inputs)
    d2 = ((x[:, :, None, :] - c[None, None, :, :]) ** 2).sum(-1)
    h = np.exp(-d2 / (2.0 * WIDTH**2))  # (N, 3, 5)
    s = res.s[:-1]
    xi = np.column_stack([
        s[:, 0] * qdm[:, 0] + s[:, 1] * qdm[:, 1],
        qdm[:, 2] * (s[:, 1] * qdm[:, 0] - s[:, 0] * qdm[:, 1]),
        s[:, 2] * qdm[:, 2],
    ])  # fmt: skip
    g = np.asarray(GAMMA)[None, :, None]
    return h, (g * h * xi[:, :, None]).reshape(len(s), 15)


def _rate_tolerance(res, expected):
    # (z[k+1] - z[k]) / Ts keeps the rounding of the Euler step and of the difference,
    # a few |z| eps / Ts; h from np.exp instead of math.exp and xi summed in another
    # order add a few ulp of |rate| (the same budget as tests/test_behaviour.py)
    dt = res.t[1] - res.t[0]
    return 4 * EPS * (np.abs(res.z[:-1]) + np.abs(res.z[1:])) / dt + 1e-12 * np.abs(expected)


# ---------------------------------------------------------------------------
# anti-windup
# ---------------------------------------------------------------------------

U_LIMIT = 30.0  # V: the reaching phase exceeds it, the tracking phase (sat law) does not


def test_freeze_holds_the_weights_exactly_over_the_saturated_periods():
    """antiwindup = 'freeze': z[k+1] == z[k] exactly whenever max |u_cmd[k]| exceeds
    the controller's u_limit, and the plain update law elsewhere.  The true plant has no
    limit here: the rule follows the controller's belief, not plant.u_max."""
    ctrl = _asmc(switching="sat", u_limit=U_LIMIT, antiwindup="freeze")
    res = _run(ctrl)
    sat = np.abs(res.u_cmd[:-1]).max(axis=1) > U_LIMIT
    step = np.diff(res.z, axis=0)
    assert np.all(step[sat] == 0.0)
    _, expected = _plain_rates(res)
    dt = res.t[1] - res.t[0]
    err = np.abs(step / dt - expected)[~sat]
    assert np.all(err <= _rate_tolerance(res, expected)[~sat]), err.max()
    # both kinds of period occur, often, and the free ones do move the weights
    assert 100 < sat.sum() < len(sat) - 100, sat.sum()
    assert np.all(np.abs(step[~sat]).max(axis=1) > 0.0)


def test_conditional_freezes_only_updates_that_push_a_saturated_input_further():
    """antiwindup = 'conditional': the weights stay exactly put in period k iff some
    input with |u_cmd_j| > u_limit would move further out under the update, i.e.
    u_cmd_j du_j > 0 with du = B_w,nom^-1 da and da = -(d f_hat / d w) w' (rebuilt
    from the plain law's rate); saturated periods with an inward update still learn."""
    ctrl = _asmc(switching="sat", u_limit=U_LIMIT, antiwindup="conditional")
    res = _run(ctrl)
    h, rate = _plain_rates(res)
    dw = rate.reshape(-1, 3, 5)
    da_hat = (h * dw).sum(-1)  # the rates of a1_hat, a2_hat, a3_hat
    qd = res.qd_meas[:-1]
    df = np.column_stack([
        da_hat[:, 0] * qd[:, 0] - da_hat[:, 1] * qd[:, 2] * qd[:, 1],
        da_hat[:, 1] * qd[:, 2] * qd[:, 0] + da_hat[:, 0] * qd[:, 1],
        da_hat[:, 2] * qd[:, 2],
    ])  # fmt: skip
    du = _solve(o.OmniRobot(LIGHT), res.q_meas[:-1], -df)
    uc = res.u_cmd[:-1]
    out = np.abs(uc) > U_LIMIT
    push = (out & (uc * du > 0.0)).any(axis=1)
    frozen = (np.diff(res.z, axis=0) == 0.0).all(axis=1)
    # leave out the periods a rounding could decide: |u_cmd_j| within 1e-9 V of the
    # limit, or a product uc du within 1e-9 of zero relative to its size (the solve
    # and the sums differ from the law's in the last bits only, ~1e-13 relative)
    close = (np.abs(np.abs(uc) - U_LIMIT) < 1e-9) | (
        out & (np.abs(uc * du) <= 1e-9 * np.abs(uc) * np.abs(du).max(axis=1, keepdims=True))
    )
    sure = ~close.any(axis=1)
    assert sure.mean() > 0.99
    np.testing.assert_array_equal(frozen[sure], push[sure])
    saturated = out.any(axis=1)
    assert push.sum() > 100 and (saturated & ~push).sum() > 20 and (~saturated).sum() > 100


# ---------------------------------------------------------------------------
# projection
# ---------------------------------------------------------------------------

W_MAX = np.array([0.4, 0.05, 0.1])  # small enough that all three nets reach a bound


def test_projection_keeps_the_weights_in_the_box_and_is_the_plain_law_inside():
    """rbf.w_max: every recorded weight lies in |w_ij| <= w_max_i (exactly); and row by
    row z[k+1] = clip(z[k] + Ts P(w'_k)), with w' the plain law's rate and P the
    projection (zero where the weight sits at a bound and w' points outward): inside
    the box the update is the plain law's."""
    ctrl = _asmc(switching="sat", w_max=W_MAX)
    res = _run(ctrl)
    bound = np.repeat(W_MAX, 5)
    assert np.all(np.abs(res.z) <= bound)
    _, rate = _plain_rates(res)
    z = res.z[:-1]
    outward = ((z >= bound) & (rate > 0)) | ((z <= -bound) & (rate < 0))
    dt = res.t[1] - res.t[0]
    expected = np.clip(z + dt * np.where(outward, 0.0, rate), -bound, bound)
    # the Euler step of the law's rate against the rebuilt one: |dt (rate - expected)|
    # within dt times the rate tolerance above, plus the rounding of z + dt rate
    tol = dt * _rate_tolerance(res, rate) + 2 * EPS * np.abs(z)
    err = np.abs(res.z[1:] - expected)
    assert np.all(err <= tol), err.max()
    at_bound = np.abs(res.z) == bound
    for i in range(3):  # every net is held at a bound in some periods
        assert at_bound[:, 5 * i : 5 * i + 5].any(axis=1).sum() > 50, i
    inside = ~outward & (np.abs(z + dt * rate) < bound)
    assert inside.mean() > 0.3  # and also moves freely inside, often


# ---------------------------------------------------------------------------
# saturation-aware switching gain
# ---------------------------------------------------------------------------


def _fit(u_eq, u_sw, limit):
    """The largest lam in [0, 1] with |u_eq + lam u_sw| <= max(limit, |u_eq|) on every
    input (docs/controllers.md §7), per row."""
    bound = np.maximum(limit, np.abs(u_eq))
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(u_sw > 0, (bound - u_eq) / u_sw, (bound + u_eq) / -u_sw)
    lam = np.where(u_sw == 0, np.inf, lam)
    return np.clip(lam.min(axis=1), 0.0, 1.0), bound


# V: the reaching phase needs more, the tracking phase less (smc: with the sign law's
# +-eta, about 45 V of the command; super-twisting's k1 |S|^(1/2) term is small)
FIT_LIMITS = {"smc": 60.0, "super-twisting": 16.0}


@pytest.mark.parametrize("name", list(FIT_LIMITS))
def test_fit_switching_scales_the_switching_part_into_the_margin(name):
    """fit_switching: u_cmd = u_eq + lam u_sw with the equivalent and switching parts of
    the law (smc: -eta sign(S); super-twisting: -k1 |S|^(1/2) sign(S), v counted in the
    equivalent part) solved with the nominal model, lam the largest factor in [0, 1]
    that fits; so |u_cmd| <= u_limit whenever |u_eq| <= u_limit."""
    nominal, limit = o.OmniRobot(LIGHT), FIT_LIMITS[name]
    cls = o.SlidingModeController if name == "smc" else o.SuperTwistingController
    ctrl = cls(model=nominal, u_limit=limit, fit_switching=True)
    res = _run(ctrl)
    qm, qdm = res.q_meas, res.qd_meas
    s = res.s
    f_nom = np.einsum("kij,kj->ki", nominal.A_w(qdm), qdm)
    a_eq = res.qdd_ref - f_nom - K * (qdm - res.qd_ref)
    if name == "smc":
        a_sw = -ETA * np.sign(s)
    else:
        a_eq = a_eq + res.z  # v
        a_sw = -ctrl.k1 * np.sqrt(np.abs(s)) * np.sign(s)
    u_eq, u_sw = _solve(nominal, qm, a_eq), _solve(nominal, qm, a_sw)
    lam, bound = _fit(u_eq, u_sw, limit)
    expected = np.clip(u_eq + lam[:, None] * u_sw, -bound, bound)
    # a general solve against the closed-form one and another operation order: a few
    # ulp of the parts (|u| up to ~1e3 V); lam carries the same relative error
    scale = np.abs(u_eq) + np.abs(u_sw)
    np.testing.assert_allclose(res.u_cmd, expected, rtol=0, atol=1e-12 * scale.max())
    fits = (np.abs(u_eq) <= limit * (1 - 1e-12)).all(axis=1)
    assert np.all(np.abs(res.u_cmd[fits]) <= limit)  # exactly: the hook clips round-off
    assert 100 < (lam < 1).sum() and 100 < (lam == 1).sum() and fits.sum() > 100


# ---------------------------------------------------------------------------
# defaults, engines, errors
# ---------------------------------------------------------------------------

FIELDS = ("q", "qd", "q_meas", "u", "u_cmd", "s", "z")


def _same_arrays(a, b):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


IDLE = {  # options that never act: a limit no command reaches, huge bounds
    "smc": (o.SlidingModeController, dict(u_limit=1e9, fit_switching=True)),
    "asmc-freeze": (
        o.AdaptiveRBFSlidingModeController,
        dict(u_limit=1e9, fit_switching=True, antiwindup="freeze", w_max=1e9),
    ),
    "asmc-conditional": (
        o.AdaptiveRBFSlidingModeController,
        dict(u_limit=1e9, fit_switching=True, antiwindup="conditional"),
    ),
    "super-twisting": (
        o.SuperTwistingController,
        dict(u_limit=1e9, fit_switching=True, antiwindup="conditional"),
    ),
    "asmc-belief-only": (o.AdaptiveRBFSlidingModeController, dict(u_limit=5.0)),
}


@pytest.mark.parametrize("case", list(IDLE))
def test_options_that_never_act_change_nothing(case):
    """A run is the same to the bit with the options on but idle (or only u_limit set,
    which alone changes nothing) as without them: the hook leaves the law's arithmetic
    alone when it does not act (the paper's runs are checked by md5 of their tables)."""
    cls, kw = IDLE[case]
    plant = o.OmniRobot(TRUE, u_max=24.0)
    plain = _run(cls(model=o.OmniRobot(LIGHT)), plant=plant, T=1.0)
    idle = _run(cls(model=o.OmniRobot(LIGHT), **kw), plant=plant, T=1.0)
    _same_arrays(plain, idle)


SMC, ASMC, STA = (o.SlidingModeController, o.AdaptiveRBFSlidingModeController,
                  o.SuperTwistingController)  # fmt: skip
OPTIONS = ("u_limit", "fit_switching", "antiwindup", "w_max")
ALL_ON = {
    "smc-sign-fit": (SMC, dict(u_limit=20.0, fit_switching=True)),
    "asmc-structured-all": (
        ASMC,
        dict(
            switching="sat",
            u_limit=20.0,
            fit_switching=True,
            antiwindup="conditional",
            w_max=(0.4, 0.05, 0.1),
            prior="nominal",
            leakage=0.1,
        ),
    ),
    "asmc-sign-freeze-projection": (
        ASMC,
        dict(u_limit=26.0, fit_switching=True, antiwindup="freeze", w_max=0.5),
    ),
    "asmc-unstructured-all": (
        ASMC,
        dict(
            form="unstructured",
            switching="tanh",
            u_limit=20.0,
            fit_switching=True,
            antiwindup="conditional",
            w_max=(2.0, 2.0, 1.0),
            inputs="state",
        ),
    ),
    "sta-fit-conditional": (STA, dict(u_limit=20.0, fit_switching=True, antiwindup="conditional")),
    "sta-freeze": (STA, dict(u_limit=20.0, antiwindup="freeze")),
}


@pytest.mark.parametrize("case", list(ALL_ON))
def test_both_engines_agree_with_every_option_on(case):
    """The Python path and the compiled kernel give the same arrays, with the options
    acting (a true limit 24 V beside the controller's own belief)."""
    if not LIBM_EXACT:
        pytest.skip("NumPy sin/cos differ from libm here: sign switching can flip")
    cls, kw = ALL_ON[case]
    plant = o.OmniRobot(TRUE, u_max=24.0)
    py = _run(cls(o.OmniRobot(LIGHT), **kw), plant=plant, T=0.6, engine="python")
    cc = _run(cls(o.OmniRobot(LIGHT), **kw), plant=plant, T=0.6, engine="compiled")
    assert py.config == cc.config
    _same_arrays(py, cc)
    # the options act in these runs: the same law without them commands otherwise
    plain = cls(o.OmniRobot(LIGHT), **{k: v for k, v in kw.items() if k not in OPTIONS})
    assert not np.array_equal(_run(plain, plant=plant, T=0.6).u_cmd, cc.u_cmd)


def test_compute_runs_the_hook():
    """Controller.compute, the loop's control step in Python, applies the hook too."""
    ctrl = o.SlidingModeController(model=o.OmniRobot(LIGHT), u_limit=10.0, fit_switching=True)
    q, dq = np.zeros(3), np.zeros(3)
    r, dr, ddr = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.zeros(3)
    u, s, _ = ctrl.compute(0.0, q, dq, r, dr, ddr, np.zeros(0))
    plain = o.SlidingModeController(model=o.OmniRobot(LIGHT))
    u0, s0, _ = plain.compute(0.0, q, dq, r, dr, ddr, np.zeros(0))
    np.testing.assert_array_equal(s, s0)
    assert np.abs(u0).max() > 10.0 and not np.array_equal(u, u0)


BAD = [
    ({"type": "asmc-rbf", "antiwindup": "freeze"}, "controller.u_limit: must be > 0"),
    ({"type": "smc", "fit_switching": True}, "controller.u_limit: must be > 0"),
    ({"type": "super-twisting", "u_limit": -24.0}, "controller.u_limit: must be > 0"),
    ({"type": "asmc-rbf", "u_limit": 24.0, "antiwindup": "hold"}, "controller.antiwindup"),
    ({"type": "asmc-rbf", "rbf": {"w_max": 0.0}}, "controller.rbf.w_max"),
    ({"type": "asmc-rbf", "rbf": {"w_max": 0.5, "w0": 1.0}}, "controller.rbf.w0"),
]


@pytest.mark.parametrize("table, field", BAD, ids=[str(t) for t, _ in BAD])
def test_bad_settings_are_one_line_errors(table, field):
    with pytest.raises(ConfigError) as info:
        validate_config({"controller": table}).build()
    assert str(info.value).startswith(field) and "\n" not in str(info.value)


def test_cli_refuses_an_option_without_the_limit():
    result = CliRunner().invoke(
        app, ["run", "--controller", "asmc-rbf", "--set", "controller.antiwindup=freeze",
              "--duration", "0.1"],
    )  # fmt: skip
    assert result.exit_code == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "controller.u_limit" in lines[0]


def test_the_shipped_study_expands_to_the_documented_design():
    """limits-24v: 11 controllers x 3 conditions x 4 references x 5 model errors x 4
    seeds (docs/controllers.md §7.6), every run believing 24 V, the options only where
    a controller's name says so."""
    from omnirobot.experiments.study import load_study

    study = load_study("limits-24v")
    assert len(study.runs) == 11 * 3 * 4 * 5 * 4 == 2640
    seen = {}
    for run in study.runs:
        c = run.config["controller"]
        assert c["u_limit"] == 24.0
        name = run.values["controller"]
        options = (c.get("fit_switching"), c.get("antiwindup"),
                   (c.get("rbf") or {}).get("w_max"))  # fmt: skip
        assert seen.setdefault(name, options) == options
        wobble = run.values["condition"].endswith("wobble")
        assert (run.config["reference"]["heading"]["kind"] == "sinusoid") == wobble
        assert (run.config["plant"]["u_max"] == 24.0) == run.values["condition"].startswith("24V")
    assert seen["asmc-rbf"] == (False, "off", None)
    assert seen["smc"][1] is None and seen["super-twisting"] == (False, "off", None)
    assert seen["asmc-rbf-all"] == (True, "conditional", [3.0, 0.4, 1.0])
    assert seen["super-twisting-limits"] == (True, "conditional", None)
