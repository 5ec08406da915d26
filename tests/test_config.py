"""Tests of omnirobot.experiments.config: defaults, overrides, errors, TOML, building a run."""

from __future__ import annotations

import sys
import typing

import numpy as np
import pytest
from pydantic import BaseModel

from omnirobot.control import (
    AdaptiveRBFSlidingModeController,
    ComputedTorqueController,
    SlidingModeController,
    default_centres,
)
from omnirobot.experiments.config import (
    ConfigError,
    RunConfig,
    apply_overrides,
    config_to_toml,
    load_config,
    parse_value,
    run_config,
    validate_config,
)
from omnirobot.plant.disturbances import (
    ConstantDisturbance,
    NoDisturbance,
    RandomDisturbance,
    SinusoidalDisturbance,
)
from omnirobot.plant.omni import OmniRobot, RobotParams
from omnirobot.plant.references import (
    CurveReference,
    SplineReference,
    StepReference,
    make_reference,
)
from omnirobot.sim.result import MeasurementNoise
from omnirobot.sim.sensors import Sensors, sensing_kind

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

UNSET_CHANGE = dict.fromkeys(
    ("M", "Iv", "Iw", "r", "L", "c", "k", "tau_c", "omega_c", "half_length", "half_width")
)


def _flatten(data, prefix=""):
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists are leaves)."""
    out = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _changed_fields(cfg: RunConfig) -> dict:
    """The fields of ``cfg`` that differ from the defaults, dotted."""
    new = _flatten(cfg.model_dump())
    old = _flatten(RunConfig().model_dump())
    assert new.keys() == old.keys()
    return {k: new[k] for k in new if new[k] != old[k]}


def _all_models(model: type[BaseModel], seen=None):
    seen = set() if seen is None else seen
    if model in seen:
        return seen
    seen.add(model)
    for info in model.model_fields.values():
        stack = [info.annotation]
        while stack:
            tp = stack.pop()
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                _all_models(tp, seen)
            stack.extend(typing.get_args(tp))
    return seen


# ---------------------------------------------------------------------------
# defaults
# ---------------------------------------------------------------------------


def test_robot_defaults_are_robotparams_and_the_papers_values():
    cfg = RunConfig()
    assert cfg.robot.params() == RobotParams()
    # section IV of the paper, on the paper's robot; the mecanum base's geometry puts its
    # wheels at the paper's L too (docs/model.md §12)
    assert cfg.robot.model_dump() == {
        "platform": "omni3",
        "M": 9.4,
        "Iv": 11.25,
        "Iw": 0.02108,
        "r": 0.0245,
        "L": 0.178,
        "c": 0.1889,
        "k": 0.448,
        # no Coulomb friction in the paper's eq. (1); 0.1 rad/s is the project's speed
        # of its smooth model, should one be set (docs/model.md §13)
        "tau_c": 0.0,
        "omega_c": 0.1,
        "half_length": 0.178 / 2**0.5,
        "half_width": 0.178 / 2**0.5,
        "wheels": [],
    }
    assert all(v == 0.0 for v in cfg.model_error.model_dump().values())


def test_controller_and_run_defaults():
    cfg = RunConfig()
    c = cfg.controller
    assert c.type == "smc"
    assert c.k == [25.0, 25.0, 58.0]  # paper
    assert c.eta == [20.0, 20.0, 20.0]  # paper
    assert c.switching == "sign"
    assert c.kp == [400.0] * 3 and c.kd == [40.0] * 3
    assert c.rbf.form == "structured" and c.rbf.n_units == 5 and c.rbf.prior == "zero"
    assert cfg.reference.type == "circle" and cfg.reference.amplitude == 1.0
    sim = cfg.simulation
    assert (sim.duration, sim.dt, sim.substeps, sim.seed) == (10.0, 0.001, 1, 0)
    assert sim.q0 == [0.0, 0.0, 0.0] and sim.qd0 == [0.0, 0.0, 0.0]
    assert sim.noise.position_std == 0.0 and sim.noise.velocity_std == 0.0
    assert cfg.plant.u_max is None and cfg.plant.disturbance.kind == "none"
    assert cfg.plant.changes == []
    assert (cfg.metrics.band, cfg.metrics.ss_fraction) == (0.02, 0.1)


@pytest.mark.parametrize(
    "ctype, library",
    [
        ("smc", SlidingModeController),
        ("asmc-rbf", AdaptiveRBFSlidingModeController),
        ("ctc", ComputedTorqueController),
    ],
)
def test_default_config_builds_the_library_defaults(ctype, library):
    """The configuration's defaults must not drift away from the classes' own."""
    cfg = validate_config({"controller": {"type": ctype}})
    plant, controller, reference, sim_kwargs = cfg.build()
    assert type(controller) is library
    assert controller.describe() == library().describe()
    assert plant.describe() == OmniRobot().describe()
    assert reference.describe() == make_reference("circle").describe()
    assert sim_kwargs == {
        "duration": 10.0,
        "dt": 0.001,
        "substeps": 1,
        "noise": MeasurementNoise(0.0, 0.0),
        "seed": 0,
        "q0": [0.0, 0.0, 0.0],
        "qd0": [0.0, 0.0, 0.0],
        "divergence_limit": 1e6,
        "sensors": Sensors(),
    }
    # the default sensors are the paper's loop (what simulate(sensors=None) runs)
    assert sensing_kind(sim_kwargs["sensors"]) == sensing_kind(None) == "ideal"


def test_every_field_documents_unit_and_allowed_range():
    models = _all_models(RunConfig)
    assert len(models) >= 15
    for model in models:
        assert model.model_config.get("extra") == "forbid", model.__name__
        assert model.__doc__, model.__name__
        for name, info in model.model_fields.items():
            text = info.description or ""
            assert "Unit: " in text and "Allowed: " in text, f"{model.__name__}.{name}: {text}"


# ---------------------------------------------------------------------------
# overrides
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "item, expected",
    [
        ("controller.k=[30,30,60]", {"controller.k": [30.0, 30.0, 60.0]}),
        ("simulation.duration=5", {"simulation.duration": 5.0}),
        ("simulation.dt=1e-4", {"simulation.dt": 1e-4}),
        ("simulation.seed=7", {"simulation.seed": 7}),
        ("plant.u_max=12.5", {"plant.u_max": 12.5}),
        ("reference.type=rose", {"reference.type": "rose"}),
        ('reference.type="eight"', {"reference.type": "eight"}),
        ("controller.rbf.form=unstructured", {"controller.rbf.form": "unstructured"}),
        ("controller.k.2=60", {"controller.k": [25.0, 25.0, 60.0]}),
        ("controller.eta=10", {"controller.eta": [10.0, 10.0, 10.0]}),
        ("model_error.M=0.3", {"model_error.M": 0.3}),
        (
            'reference.heading={kind="ramp", rate=0.5}',
            {"reference.heading.kind": "ramp", "reference.heading.rate": 0.5},
        ),
        (
            "plant.changes=[{t=1, M=14.4}]",
            {"plant.changes": [UNSET_CHANGE | {"t": 1.0, "M": 14.4}]},
        ),
    ],
)
def test_override_changes_exactly_the_named_field(item, expected):
    cfg = validate_config(apply_overrides({}, [item]))
    changed = _changed_fields(cfg)
    assert changed == expected
    for key, value in expected.items():
        assert type(changed[key]) is type(value)


def test_override_to_none_and_back():
    cfg = validate_config(apply_overrides({"plant": {"u_max": 10}}, ["plant.u_max=none"]))
    assert cfg.plant.u_max is None
    cfg = validate_config(apply_overrides({}, ["plant.u_max=12", "plant.u_max=null"]))
    assert cfg.plant.u_max is None


def test_overrides_apply_in_order_and_keep_the_rest_of_the_file():
    data = {"controller": {"type": "ctc", "kp": [100, 100, 100]}, "simulation": {"seed": 3}}
    out = apply_overrides(data, ["simulation.seed=4", "simulation.seed=5", "controller.kd=20"])
    assert data == {"controller": {"type": "ctc", "kp": [100, 100, 100]}, "simulation": {"seed": 3}}
    cfg = validate_config(out)
    assert cfg.simulation.seed == 5
    assert cfg.controller.type == "ctc" and cfg.controller.kp == [100.0] * 3
    assert cfg.controller.kd == [20.0] * 3


@pytest.mark.parametrize(
    "text, expected",
    [
        ("5", 5),
        ("5.0", 5.0),
        ("-1e-3", -1e-3),
        ("[30, 30, 60]", [30, 30, 60]),
        ("rose", "rose"),
        ('"none"', "none"),
        ("none", None),
        ("NULL", None),
        ("true", True),
        (" 3 ", 3),
        ("a b", "a b"),
        ("1\nw = 2", "1\nw = 2"),
        ("", ""),
    ],
)
def test_parse_value(text, expected):
    value = parse_value(text)
    assert value == expected and type(value) is type(expected)


@pytest.mark.parametrize(
    "item, field, allowed",
    [
        ("controller.foo=1", "controller.foo", "type, k, eta, switching"),
        ("foo=1", "foo", "robot, model_error, nominal, plant, controller, reference"),
        ("simulation.noise.sigma=1", "simulation.noise.sigma", "position_std, velocity_std"),
        ("controller.rbf.units=3", "controller.rbf.units", "form, n_units"),
    ],
)
def test_unknown_override_key_names_key_and_lists_allowed(item, field, allowed):
    with pytest.raises(ConfigError) as info:
        apply_overrides({}, [item])
    msg = str(info.value)
    assert msg.startswith(field + ":")
    assert allowed in msg
    assert "\n" not in msg


@pytest.mark.parametrize(
    "item, words",
    [
        ("controller.k", ["--set", "key=value", "controller.k"]),
        ("=5", ["--set"]),
        ("controller..k=1", ["--set"]),
        ("controller.k.x=1", ["controller.k.x", "not a table"]),
        ("controller.k.3=1", ["controller.k.3", "out of range"]),
        ("controller.type.x=1", ["controller.type.x", "not a table"]),
    ],
)
def test_malformed_overrides(item, words):
    with pytest.raises(ConfigError) as info:
        apply_overrides({}, [item])
    for word in words:
        assert word in str(info.value)


# ---------------------------------------------------------------------------
# validation errors
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "data, message",
    [
        ({"controller": {"k": [-1, 25, 58]}}, "controller.k.0: must be > 0 (1/s) (got -1)"),
        ({"simulation": {"duration": -5}}, "simulation.duration: must be > 0 s (got -5)"),
        ({"simulation": {"dt": -0.001}}, "simulation.dt: must be > 0 s (got -0.001)"),
        ({"simulation": {"duration": 1, "dt": 2}}, "simulation.dt: must be <= simulation.duration"),
        ({"simulation": {"duration": float("inf")}}, "simulation.duration: must be a finite"),
        ({"simulation": {"seed": -1}}, "simulation.seed: must be >= 0 (got -1)"),
        ({"simulation": {"seed": 1.5}}, "simulation.seed: must be an integer (got 1.5)"),
        ({"simulation": {"substeps": 0}}, "simulation.substeps: must be >= 1"),
        ({"simulation": {"q0": [0, 0]}}, "simulation.q0: must have exactly 3 entries (got 2)"),
        (
            {"simulation": {"noise": {"position_std": -1}}},
            "simulation.noise.position_std: must be >= 0",
        ),
        ({"robot": {"M": 0}}, "robot.M: must be > 0 kg (got 0)"),
        ({"robot": {"c": -0.1}}, "robot.c: must be >= 0"),
        ({"robot": {"M": "heavy"}}, "robot.M: must be a number (kg) (got 'heavy')"),
        ({"robot": {"M": True}}, "robot.M: must be a number"),
        ({"model_error": {"M": -1}}, "model_error.M: must be > -1 (got -1)"),
        ({"reference": {"type": "square"}}, "reference.type: must be one of 'circle'"),
        ({"reference": {"amplitude": 0}}, "reference.amplitude: must be > 0 m"),
        ({"controller": {"type": "pid"}}, "controller.type: must be one of 'smc'"),
        ({"controller": {"eta": [0, 0, -2]}}, "controller.eta.2: must be >= 0 rad/s^2 (got -2)"),
        ({"controller": {"rbf": {"n_units": 0}}}, "controller.rbf.n_units: must be >= 1"),
        ({"plant": {"u_max": -1}}, "plant.u_max: must be > 0 V (got -1)"),
        ({"plant": {"changes": [{"t": 1, "M": -1}]}}, "plant.changes.0.M: must be > 0 kg"),
        ({"plant": {"changes": [{"M": 1}]}}, "plant.changes.0.t: required"),
        ({"plant": {"disturbance": {"kind": "gust"}}}, "plant.disturbance.kind: must be one of"),
        ({"metrics": {"band": 1}}, "metrics.band: must be < 1 (got 1)"),
        ({"metrics": {"ss_fraction": 0}}, "metrics.ss_fraction: must be > 0"),
        ({"reference": {"type": "spline"}}, "reference.spline.times: need at least 2 points"),
        (
            {
                "reference": {
                    "type": "spline",
                    "spline": {"times": [0, 2, 1], "poses": [[0, 0, 0]] * 3},
                }
            },
            "reference.spline.times: must be strictly increasing",
        ),
        (
            {"reference": {"type": "spline", "spline": {"times": [0, 1], "poses": [[0, 0, 0]]}}},
            "reference.spline.poses: need one [x, y, phi] per time",
        ),
        ({"controller": {"gains": 1}}, "controller.gains: unknown field; allowed in [controller]"),
        ({"robots": {}}, "robots: unknown field; allowed at the top level: robot,"),
        ({"robot": 5}, "robot: must be a table"),
    ],
)
def test_bad_values_give_one_line_naming_the_field(data, message):
    with pytest.raises(ConfigError) as info:
        validate_config(data)
    msg = str(info.value)
    assert msg.startswith(message), msg
    assert "\n" not in msg
    assert isinstance(info.value, ValueError)


def test_several_errors_are_joined_on_one_line():
    with pytest.raises(ConfigError) as info:
        validate_config({"robot": {"M": -1, "r": -2}})
    msg = str(info.value)
    assert "robot.M: must be > 0" in msg and "robot.r: must be > 0" in msg
    assert "; " in msg and "\n" not in msg


def test_python_sequences_and_scalars_are_accepted():
    cfg = RunConfig.model_validate(
        {"controller": {"k": (30, 30, 60), "eta": np.float64(5.0), "kp": np.array([1, 2, 3])}}
    )
    assert cfg.controller.k == [30.0, 30.0, 60.0]
    assert cfg.controller.eta == [5.0, 5.0, 5.0]
    assert cfg.controller.kp == [1.0, 2.0, 3.0]


# ---------------------------------------------------------------------------
# TOML
# ---------------------------------------------------------------------------


def _rich_config() -> RunConfig:
    return validate_config(
        {
            "robot": {"M": 12.0, "c": 0.0},
            "model_error": {"M": 0.3, "k": -0.2},
            "plant": {
                "u_max": 12.0,
                "disturbance": {"kind": "sinusoid", "amplitude": [0.1, 0.2, 0.3], "phase": 1},
                "changes": [{"t": 2.0, "M": 14.4}, {"t": 3.5, "c": 0.3, "k": 0.5}],
            },
            "controller": {"type": "asmc-rbf", "k": [1, 2, 3], "rbf": {"n_units": 7, "w0": -0.5}},
            "reference": {
                "type": "spline",
                "spline": {"times": [0, 1.5, 3], "poses": [[0, 0, 0], [1, 2, 0.5], [2, 0, 1e-7]]},
                "heading": {"kind": "sinusoid", "amplitude": 0.25},
            },
            "simulation": {"duration": 3.0, "dt": 1.0 / 3000, "seed": 123456789, "q0": [0.1, 0, 0]},
            "metrics": {"band": 0.05},
        }
    )


@pytest.mark.parametrize("comments", [False, True])
@pytest.mark.parametrize("make", [RunConfig, _rich_config])
def test_toml_round_trip(make, comments):
    cfg = make()
    text = config_to_toml(cfg, comments=comments)
    assert RunConfig.model_validate(tomllib.loads(text)) == cfg
    assert validate_config(tomllib.loads(text)).model_dump() == cfg.model_dump()


def test_toml_omits_none_and_writes_tables():
    text = config_to_toml(_rich_config())
    assert "[[plant.changes]]" in text and "[controller.rbf]" in text
    data = tomllib.loads(text)
    assert data["plant"]["changes"][0] == {"t": 2.0, "M": 14.4}  # unset values omitted
    assert "u_max" not in tomllib.loads(config_to_toml(RunConfig()))["plant"]


def test_toml_writer_escapes_strings():
    data = {"a": {"s": 'q"uote\\ back\nslash\t\x01\x7f é', "key with space": [1, 2.5, True]}}
    assert tomllib.loads(config_to_toml(data)) == data


def test_load_config(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[controller]\ntype = "ctc"\n\n[simulation]\nduration = 2\n')
    cfg = load_config(path)
    assert cfg.controller.type == "ctc"
    assert cfg.simulation.duration == 2.0
    assert _changed_fields(cfg) == {"controller.type": "ctc", "simulation.duration": 2.0}
    path.write_text(config_to_toml(_rich_config()))
    assert load_config(str(path)) == _rich_config()


def test_load_config_errors(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match="^config file not found: .*nope.toml$"):
        load_config(missing)
    bad = tmp_path / "bad.toml"
    bad.write_text("[simulation]\nduration = = 5\n")
    with pytest.raises(ConfigError) as info:
        load_config(bad)
    msg = str(info.value)
    assert "bad.toml" in msg and "line 2" in msg and "\n" not in msg
    invalid = tmp_path / "invalid.toml"
    invalid.write_text("[simulation]\nduration = -5\n")
    with pytest.raises(ConfigError) as info:
        load_config(invalid)
    assert str(info.value).endswith("invalid.toml: simulation.duration: must be > 0 s (got -5)")


# ---------------------------------------------------------------------------
# building and running
# ---------------------------------------------------------------------------


def test_model_error_changes_only_the_controllers_nominal_model():
    cfg = validate_config({"model_error": {"M": 0.3, "c": -0.5, "k": 0.1}})
    plant, controller, _, _ = cfg.build()
    true = RobotParams()
    assert plant.params == true  # the plant keeps the true parameters
    nominal = controller.model.params
    assert nominal.M == pytest.approx(true.M * 1.3)
    assert nominal.c == pytest.approx(true.c * 0.5)
    assert nominal.k == pytest.approx(true.k * 1.1)
    assert (nominal.Iv, nominal.Iw, nominal.r, nominal.L) == (true.Iv, true.Iw, true.r, true.L)
    assert controller.model is not plant
    assert controller.model.coefficients != plant.coefficients
    # the controller sees only its nominal model: no disturbance, no limit
    assert isinstance(controller.model.disturbance, NoDisturbance)
    assert controller.model.u_max is None and controller.model.changes == ()
    # without model error the nominal model is the true one
    _, exact, _, _ = RunConfig().build()
    assert exact.model.params == true


def test_model_error_changes_the_run_and_is_recorded():
    base = {"simulation": {"duration": 0.3}, "reference": {"type": "rose"}}
    exact = run_config(validate_config(base))
    wrong = run_config(validate_config(base | {"model_error": {"M": 0.5, "Iv": 0.5}}))
    assert not np.array_equal(exact.q, wrong.q)
    assert wrong.config["plant"]["params"]["M"] == 9.4
    assert wrong.config["controller"]["nominal"]["params"]["M"] == pytest.approx(9.4 * 1.5)


def test_parameter_changes_accumulate_over_the_robot():
    cfg = validate_config(
        {"plant": {"changes": [{"t": 5, "c": 0.3}, {"t": 2, "M": 14.4}], "u_max": 10}}
    )
    plant, _, _, _ = cfg.build()
    assert plant.u_max == 10.0
    assert [ch.t for ch in plant.changes] == [2.0, 5.0]
    assert plant.changes[0].params == RobotParams(M=14.4)
    assert plant.changes[1].params == RobotParams(M=14.4, c=0.3)
    assert plant.params_at(1.0) == RobotParams()


@pytest.mark.parametrize(
    "dist, cls",
    [
        ({"kind": "none"}, NoDisturbance),
        ({"kind": "constant", "value": [1, 2, 3]}, ConstantDisturbance),
        ({"kind": "sinusoid", "amplitude": 1, "frequency": 2}, SinusoidalDisturbance),
        ({"kind": "random", "std": [0.1, 0.1, 0]}, RandomDisturbance),
    ],
)
def test_disturbances_build(dist, cls):
    plant, _, _, _ = validate_config({"plant": {"disturbance": dist}}).build()
    assert type(plant.disturbance) is cls
    described = plant.disturbance.describe()
    for key, value in dist.items():
        if key != "kind":
            assert described[key] == list(np.broadcast_to(np.asarray(value, float), 3))


def test_references_and_rbf_build():
    cfg = validate_config(
        {
            "controller": {"type": "asmc-rbf", "rbf": {"n_units": 3, "centre_span": 2.0}},
            "reference": {"type": "rose", "amplitude": 0.5, "petals": 3, "centre": [1, -1]},
        }
    )
    _, controller, reference, _ = cfg.build()
    assert isinstance(reference, CurveReference) and reference.curve == "rose"
    assert reference.amplitude == 0.5 and reference.petals == 3 and reference.centre == (1, -1)
    np.testing.assert_array_equal(controller.centres[0], default_centres(3, 5, 2.0))
    assert controller.n_units == 3
    _, _, step, _ = validate_config({"reference": {"type": "step"}}).build()
    assert isinstance(step, StepReference) and step.target.tolist() == [1.0, 1.0, 0.0]
    spline_cfg = {"type": "spline", "spline": {"times": [0, 1], "poses": [[0, 0, 0], [1, 1, 0]]}}
    _, _, spline, _ = validate_config({"reference": spline_cfg}).build()
    assert isinstance(spline, SplineReference)


def test_library_rejections_become_config_errors():
    # a periodic spline must start and end at the same pose: scipy rejects it at build()
    cfg = validate_config(
        {
            "reference": {
                "type": "spline",
                "spline": {"times": [0, 1], "poses": [[0, 0, 0], [1, 1, 0]], "bc_type": "periodic"},
            }
        }
    )
    with pytest.raises(ConfigError) as info:
        cfg.build()
    assert str(info.value).startswith("reference.spline: ")
    assert "\n" not in str(info.value)


def test_run_config_records_the_resolved_config():
    cfg = validate_config({"simulation": {"duration": 0.2, "seed": 5}})
    result = run_config(cfg)
    assert result.config["config"] == cfg.model_dump(mode="json")
    assert result.config["seed"] == 5
    assert len(result.t) == 201
