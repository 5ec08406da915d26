"""The physical figures of a run (docs/metrics.md §7): their definitions on constructed
signals with closed forms, the wheel speeds of a run against the rolling constraint
written out here, the checks against the limit and the supply, and where they appear
(metrics.json, ``omnirobot run``, the configuration)."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

import omnirobot as om
from omnirobot.analysis.claims import format_volts, physical_consequence, physical_flag
from omnirobot.analysis.metrics import PHYSICAL_FLAGS, PHYSICAL_KEYS, physical_figures
from omnirobot.cli.app import app
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import config_to_toml, run_config, validate_config
from omnirobot.sim import wheels

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

# ---------------------------------------------------------------------------
# definitions on constructed signals
# ---------------------------------------------------------------------------

# a non-uniform grid: the rectangle sums weight each held input by its own period
T = np.array([0.0, 0.1, 0.3, 0.6, 1.0, 1.5])
DT = np.diff(T)  # 0.1, 0.2, 0.3, 0.4, 0.5


def test_peaks_and_rms_use_the_held_rows_only():
    # row k is held over [t_k, t_{k+1}); the last row (1e6 V) is never applied
    u = np.array([[1.0, -2.0], [3.0, 0.0], [-4.0, 1.0], [0.0, 0.0], [2.0, 2.0], [1e6, -1e6]])
    out = physical_figures(T, u)
    assert out["u_peak"] == 4.0
    assert out["u_cmd_peak"] == 4.0  # no command given: the applied input
    # sum_k dt_k * mean_i u_ki^2 = 0.1*2.5 + 0.2*4.5 + 0.3*8.5 + 0.4*0 + 0.5*4 = 5.7,
    # over t_N - t_0 = 1.5 s; 1e-15 relative: a few roundings of sums of 5 terms
    assert out["u_rms"] == pytest.approx(math.sqrt(5.7 / 1.5), rel=1e-15)


def test_rms_of_a_sine_and_cosine_pair_is_a_over_sqrt2():
    # mean over the two inputs of (A sin)^2 and (A cos)^2 is A^2/2 at every row, so
    # u_rms = A / sqrt(2) exactly, on any grid; 1e-14 relative: the rounding of
    # sin^2 + cos^2 = 1 summed over 1000 rows
    t = np.sort(np.random.default_rng(0).uniform(0.0, 3.0, 1001))
    a = 17.0
    u = np.column_stack([a * np.sin(5 * t), a * np.cos(5 * t)])
    assert physical_figures(t, u)["u_rms"] == pytest.approx(a / math.sqrt(2), rel=1e-14)


def test_saturated_time_counts_the_periods_whose_command_exceeds_the_limit():
    # limit 5 V: periods 1 (|-7| > 5) and 3 (6 > 5) are saturated, period 2 is exactly at
    # the limit (not beyond it), the last row (99 V) is never applied
    u_cmd = np.array([[1.0, 2.0], [-7.0, 0.0], [5.0, -5.0], [0.0, 6.0], [0.0, 0.0], [99.0, 0.0]])
    u = np.clip(u_cmd, -5.0, 5.0)
    out = physical_figures(T, u, u_cmd, u_max=5.0)
    assert out["saturated_time"] == pytest.approx(DT[1] + DT[3], rel=1e-15)
    assert out["u_cmd_peak"] == 7.0 and out["u_peak"] == 5.0
    assert out["over_limit"] is True and out["u_max"] == 5.0
    # a limit never reached: 0 s, not flagged
    calm = physical_figures(T, u, u, u_max=50.0)
    assert calm["saturated_time"] == 0.0 and calm["over_limit"] is False


def test_no_limit_no_supply_check_no_motor_no_wheels_are_null():
    u = np.ones((T.size, 3))
    out = physical_figures(T, u)
    for key in (
        "saturated_time",
        "over_limit",
        "over_supply",
        "over_supply_time",
        "supply_check",
        "u_max",
        "current_peak",
        "energy",
        "energy_regenerated",
        "wheel_speed_peak",
        "speed_peak",
    ):
        assert out[key] is None, key
    # supply_check = 0 means no check, as in [metrics] supply_check
    assert physical_figures(T, u, supply_check=0.0)["over_supply"] is None
    assert set(out) == {*PHYSICAL_KEYS, *PHYSICAL_FLAGS, "u_max", "supply_check"}
    json.dumps(out, allow_nan=False)  # strict JSON


def test_supply_check_and_the_time_above_it():
    u = np.array([[30.0, 0.0], [0.0, -25.0], [24.0, 24.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    out = physical_figures(T, u, supply_check=24.0)
    assert out["over_supply"] is True and out["supply_check"] == 24.0
    # periods 0 and 1 above 24 V; period 2 at exactly 24 V is not above it
    assert out["over_supply_time"] == pytest.approx(DT[0] + DT[1], rel=1e-15)
    assert physical_figures(T, u, supply_check=30.0)["over_supply"] is False


def test_speeds_are_the_largest_over_every_row():
    vel = np.zeros((T.size, 2))
    vel[-1] = (3.0, -4.0)  # the last row counts: the state is recorded there
    ws = np.zeros((T.size, 3))
    ws[2, 1] = -60.0
    out = physical_figures(T, np.zeros((T.size, 3)), velocity=vel, wheel_speed=ws)
    assert out["speed_peak"] == 5.0
    assert out["wheel_speed_peak"] == 60.0


def test_energy_of_a_held_voltage_and_a_linear_current():
    # u = 2 V held, i(t) = t A: P = 2 t W, energy = int_0^1.5 2 t dt = 2.25 J (the
    # trapezoid of a linear current is exact); 1e-15: roundings of 5 terms
    t = T
    u = np.column_stack([np.full(t.size, 2.0), np.zeros(t.size)])
    i = np.column_stack([t, np.full(t.size, 100.0)])  # 100 A on a wheel at 0 V: no power
    out = physical_figures(t, u, current=i)
    assert out["energy"] == pytest.approx(2.25, rel=1e-15)
    assert out["energy_regenerated"] == 0.0
    assert out["current_peak"] == 100.0


def test_regenerated_energy_is_the_negative_part_of_the_bus_power():
    # u = 2 V, i = 1 - 2t on [0, 1] (grid node at 0.5): P = 2 - 4t, net int = 0 J,
    # negative part int_0.5^1 (4t - 2) dt = 0.5 J; 1e-12: roundings of 20 terms
    t = np.linspace(0.0, 1.0, 21)
    u = np.full((t.size, 1), 2.0)
    i = (1.0 - 2.0 * t)[:, None]
    out = physical_figures(t, u, current=i)
    assert out["energy"] == pytest.approx(0.0, abs=1e-12)
    assert out["energy_regenerated"] == pytest.approx(0.5, rel=1e-12)
    # a wheel braking while another drives feeds it first: no regeneration at the bus
    u2 = np.column_stack([np.full(t.size, 2.0), np.full(t.size, 2.0)])
    i2 = np.column_stack([np.full(t.size, -1.0), np.full(t.size, 3.0)])
    out2 = physical_figures(t, u2, current=i2)
    assert out2["energy"] == pytest.approx(4.0, rel=1e-14)  # (2*-1 + 2*3) W over 1 s
    assert out2["energy_regenerated"] == 0.0


def test_non_finite_figures_become_null_and_bad_input_raises():
    u = np.zeros((T.size, 2))
    u[0, 0] = np.inf
    assert physical_figures(T, u)["u_peak"] is None
    with pytest.raises(ValueError, match="u_cmd must have shape"):
        physical_figures(T, np.zeros((T.size, 2)), np.zeros((T.size, 3)))
    with pytest.raises(ValueError, match="velocity must have shape"):
        physical_figures(T, np.zeros((T.size, 2)), velocity=np.zeros((T.size, 3)))
    with pytest.raises(ValueError, match="u_max must be"):
        physical_figures(T, np.zeros((T.size, 2)), u_max=-1.0)


# ---------------------------------------------------------------------------
# the words of the checks (analysis/claims.py)
# ---------------------------------------------------------------------------


def test_words_of_the_checks():
    assert format_volts(1638.8) == "1.64 kV" and format_volts(132.14) == "132 V"
    run = {
        "u_peak": 1638.8,
        "over_supply": True,
        "supply_check": 24.0,
        "over_supply_time": 9.98,
        "over_limit": None,
    }
    assert physical_flag(run) == "needs 1.64 kV, beyond a 24 V supply (above it 9.98 s)"
    assert physical_flag(run, brief=True) == "needs 1.64 kV, beyond a 24 V supply"
    assert "no robot with that supply" in physical_consequence(run)
    limited = {
        "u_cmd_peak": 139.4,
        "u_max": 24.0,
        "saturated_time": 2.0,
        "over_limit": True,
        "over_supply": False,
    }
    assert physical_flag(limited) == "asks for 139 V at its 24 V limit (saturated 2 s)"
    assert physical_consequence(limited).startswith("the controller asks for more")
    other = dict(limited, u_cmd_peak=1630.0, u_max=1000.0, saturated_time=0.04)
    assert physical_flag([limited, other]) == (
        "asks for up to 1.63 kV at limits of 24 V to 1 kV (saturated up to 2 s)"
    )
    ok = {"over_limit": False, "over_supply": False}
    assert physical_flag(ok) is None and physical_consequence([ok, {}]) is None


# ---------------------------------------------------------------------------
# a run: wheel speeds, saturation, both engines
# ---------------------------------------------------------------------------

CIRCLE = om.make_reference("circle")


def rolling_constraint(q: np.ndarray, qd: np.ndarray, r: float, L: float) -> np.ndarray:
    """omega_i = (-sin(phi + delta_i) xdot + cos(phi + delta_i) ydot + L phidot) / r,
    docs/conventions.md §1, with each angle evaluated directly (not the plant's
    addition formulas)."""
    delta = np.array([np.pi / 6, 5 * np.pi / 6, 3 * np.pi / 2])
    ang = q[:, 2:3] + delta
    return (-np.sin(ang) * qd[:, 0:1] + np.cos(ang) * qd[:, 1:2] + L * qd[:, 2:3]) / r


def test_wheel_speeds_of_a_run_follow_the_rolling_constraint():
    res = om.simulate(om.OmniRobot(), om.SlidingModeController(), CIRCLE, duration=1.0)
    p = om.RobotParams()
    expected = rolling_constraint(res.q, res.qd, p.r, p.L)
    # 1e-12 rad/s: the plant uses addition formulas for sin(phi + delta), a few ulps
    # of speeds up to ~60 rad/s
    np.testing.assert_allclose(res.wheel_speed, expected, rtol=0, atol=1e-12)
    phys = res.physical()
    assert phys["wheel_speed_peak"] == pytest.approx(np.abs(expected).max(), abs=1e-12)
    # 1e-15 relative: hypot and sqrt(x^2 + y^2) may round differently by an ulp
    assert phys["speed_peak"] == pytest.approx(np.hypot(res.qd[:, 0], res.qd[:, 1]).max(),
                                               rel=1e-15)  # fmt: skip


def test_wheel_speeds_use_the_parameters_in_force():
    # the wheel radius doubles at t = 0.3 s: the rows from k = 300 on use it
    big = om.RobotParams(r=2 * om.RobotParams().r)
    plant = om.OmniRobot(changes=[om.ParameterChange(0.3, big)])
    res = om.simulate(plant, om.ComputedTorqueController(), CIRCLE, duration=0.5)
    p = om.RobotParams()
    before = rolling_constraint(res.q[:300], res.qd[:300], p.r, p.L)
    after = rolling_constraint(res.q[300:], res.qd[300:], big.r, p.L)
    # 1e-12 rad/s: as above
    np.testing.assert_allclose(res.wheel_speed[:300], before, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.wheel_speed[300:], after, rtol=0, atol=1e-12)


def test_compiled_and_python_row_maps_agree_to_the_bit(monkeypatch):
    rng = np.random.default_rng(3)
    q, qd = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    t = np.arange(500) * 1e-3
    plant = om.OmniRobot()
    import numba  # noqa: F401 - loaded: the compiled row map

    monkeypatch.setattr(wheels, "_ROWS", {})
    compiled = wheels.wheel_speeds_of(plant, t, q, qd)
    assert wheels._ROWS["omni"][1] == "compiled"
    monkeypatch.setattr(wheels, "_ROWS", {})
    monkeypatch.delitem(sys.modules, "numba")  # as on the Python path: Numba not loaded
    python = wheels.wheel_speeds_of(plant, t, q, qd)
    assert wheels._ROWS["omni"][1] == "python"
    np.testing.assert_array_equal(compiled, python)


def test_both_engines_give_the_same_physical_figures():
    kw = dict(plant=om.OmniRobot(u_max=12.0), controller=om.SlidingModeController(),
              reference=CIRCLE, duration=0.05)  # fmt: skip
    py = om.simulate(**kw, engine="python")
    cc = om.simulate(**kw, engine="compiled")
    np.testing.assert_array_equal(py.wheel_speed, cc.wheel_speed)
    assert py.physical(supply_check=24.0) == cc.physical(supply_check=24.0)


def test_saturated_time_of_a_run_is_the_periods_the_limit_changed():
    res = om.simulate(om.OmniRobot(u_max=24.0), om.SlidingModeController(), CIRCLE, duration=1.0)
    phys = res.physical()
    assert phys["u_max"] == 24.0  # from the run's record of the plant
    # independently: the periods whose applied input differs from the command
    clipped = np.any(res.u[:-1] != res.u_cmd[:-1], axis=1)
    # 1e-12 s: a sum of up to 1000 periods of 1 ms
    assert phys["saturated_time"] == pytest.approx(clipped.sum() * 1e-3, abs=1e-12)
    assert phys["u_peak"] == 24.0 and phys["u_cmd_peak"] > 24.0 and phys["over_limit"]


def test_a_plant_without_wheels_has_no_wheel_speeds():
    class Point(om.SecondOrderPlant):
        """A unit point mass in the plane with a heading: qddot = u."""

        n = 3
        coordinate_names = ("x", "y", "phi")

        def drift(self, q, qdot):
            return np.zeros_like(np.asarray(q, float))

        def input_matrix(self, q):
            return np.broadcast_to(np.eye(3), np.shape(q)[:-1] + (3, 3)).copy()

    ctrl = om.ComputedTorqueController(model=Point())
    res = om.simulate(Point(), ctrl, CIRCLE, duration=0.2)
    assert res.wheel_speed is None
    phys = res.physical()
    assert phys["wheel_speed_peak"] is None and phys["speed_peak"] is not None


# ---------------------------------------------------------------------------
# configuration, metrics.json, omnirobot run
# ---------------------------------------------------------------------------


def test_supply_check_setting_none_round_trips_as_zero():
    cfg = validate_config({"metrics": {"supply_check": None}})
    assert cfg.metrics.supply_check == 0.0
    again = validate_config(tomllib.loads(config_to_toml(cfg)))
    assert again == cfg
    assert validate_config({}).metrics.supply_check == 24.0
    with pytest.raises(ConfigError, match=r"metrics\.supply_check: must be >= 0"):
        validate_config({"metrics": {"supply_check": -1.0}})


def test_configured_supply_check_reaches_the_metrics():
    base = {"simulation": {"duration": 0.5}}
    res = run_config(validate_config(base))
    assert res.metrics()["physical"]["supply_check"] == 24.0
    assert res.metrics()["physical"]["over_supply"] is True  # the sign-law SMC: > 100 V
    off = run_config(validate_config({**base, "metrics": {"supply_check": 0}}))
    assert off.metrics()["physical"]["over_supply"] is None


def _run(*args: str):
    return CliRunner().invoke(app, ["run", *args])


def test_run_prints_the_physical_line_and_one_warning(tmp_path):
    proc = _run("--duration", "0.5", "--out", str(tmp_path / "a"))
    assert proc.exit_code == 0, proc.stderr
    assert "physical: peak u 1" in proc.stdout and "saturated n/a (no limit)" in proc.stdout
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: smc needs ")
    assert "beyond a 24 V supply" in lines[0]
    saved = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert saved["physical"]["over_supply"] is True
    assert saved["physical"]["u_peak"] > 24.0
    # no check and no limit: nothing to warn about
    quiet = _run("--duration", "0.5", "--json", "--set", "metrics.supply_check=none")
    assert quiet.exit_code == 0 and quiet.stderr == ""
    assert json.loads(quiet.stdout)["physical"]["over_supply"] is None
    bad = _run("--set", "metrics.supply_check=-3")
    assert bad.exit_code == 2
    assert bad.stderr.strip() == "error: metrics.supply_check: must be >= 0 V (got -3)"


# ---------------------------------------------------------------------------
# with a motor model (docs/motors.md): currents and the energy state
# ---------------------------------------------------------------------------


def test_energy_from_a_cumulative_energy_state():
    # E(t) = t^2 - t on the grid T: E = 0, -0.09, -0.21, -0.24, 0, 0.75 J, increments
    # -0.09, -0.12, -0.03, 0.24, 0.75 J: net 0.75 J, regenerated 0.09 + 0.12 + 0.03 =
    # 0.24 J (the period [0.3, 0.6] falls then rises: only its net counts); 1e-14:
    # roundings of 5 terms
    e = T * T - T
    out = physical_figures(T, np.zeros((T.size, 3)), current=np.zeros((T.size, 3)), energy=e)
    assert out["energy"] == pytest.approx(0.75, rel=1e-14)
    assert out["energy_regenerated"] == pytest.approx(0.24, rel=1e-14)
    assert out["current_peak"] == 0.0
    # the energy state wins over the currents' trapezoid (which is 0 here)
    assert physical_figures(T, np.zeros((T.size, 3)), energy=e)["current_peak"] is None


def test_a_run_with_a_motor_has_its_currents_and_energy():
    from omnirobot.plant.motor import MOTORS, Motor

    mot = Motor(**MOTORS["pololu-37d-10"])
    plant = om.OmniRobot(motor=mot)
    ctrl = om.SlidingModeController(om.OmniRobot(mot.equivalent(om.RobotParams())))
    res = om.simulate(plant, ctrl, CIRCLE, duration=0.5, substeps=2)
    phys = res.physical(supply_check=24.0)
    assert phys["current_peak"] == np.abs(res.currents).max()
    assert phys["energy"] == res.energy[-1] - res.energy[0]
    # the energy state integrates sum u i with the RK4 stages; the trapezoid of the
    # recorded currents over the held voltage agrees to 1e-3 relative (the current
    # relaxes with L/R = 0.92 ms, about one period: not linear within it)
    trapezoid = np.sum(
        np.diff(res.t) * np.sum(res.u[:-1] * 0.5 * (res.currents[:-1] + res.currents[1:]), 1)
    )
    assert phys["energy"] == pytest.approx(trapezoid, rel=1e-3)
    # the motor's supply is the limit: the sign-law SMC asks for more than 12 V
    assert phys["u_max"] == mot.supply == 12.0 and phys["over_limit"] is True
    assert phys["u_peak"] == 12.0 and phys["over_supply"] is False


@pytest.mark.slow
def test_saturated_time_with_a_computation_delay():
    # with a computation delay of c periods the command of row j is held over period
    # j + c (docs/sensors.md §5): the commands of rows 0..N-1-c are the ones applied
    c = 3
    plant = om.OmniRobot(u_max=24.0)
    res = om.simulate(plant, om.SlidingModeController(), CIRCLE, duration=0.5,
                      sensors=om.Sensors(compute_delay=c))  # fmt: skip
    n = len(res.t) - 1
    over = np.abs(res.u_cmd[: n - c]).max(axis=1) > 24.0
    phys = res.physical()
    # 1e-12 s: a sum of up to 500 periods of 1 ms
    assert phys["saturated_time"] == pytest.approx(over.sum() * 1e-3, abs=1e-12)
    assert phys["u_cmd_peak"] == np.abs(res.u_cmd[: n - c]).max()
    assert np.all(res.u[:c] == 0.0) and phys["u_peak"] == 24.0
