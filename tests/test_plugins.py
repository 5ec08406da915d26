"""Plug-ins: the example package of examples/plugin is built and installed (into a
temporary folder put on PYTHONPATH, as pip would install it beside omnirobot), found
through its entry points, and run from the CLI, TOML experiments and studies, and on
the compiled engine.  A broken plug-in is named with its error and the rest works."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from cli_process import SRC, CliSession, cli

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "examples" / "plugin"


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """examples/plugin installed into a folder of its own (no network: no build isolation)."""
    target = tmp_path_factory.mktemp("site")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--target", str(target), str(PLUGIN)],
        check=True, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert (target / "omnirobot_example").is_dir()
    return target


@pytest.fixture(scope="module")
def plugged(site):
    """One interpreter with the plug-in on its path, for the commands of several tests:
    the plug-in's kernels share their compiled callees (cli_process.CliSession)."""
    with CliSession(env=_env(site)) as session:
        yield session


def _env(*paths: Path) -> dict:
    return {"PYTHONPATH": ":".join([str(SRC), *map(str, paths)])}


def test_plugins_are_listed(plugged):
    out = plugged.cli("list", "--json")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    controllers = {c["name"]: c for c in rows["controllers"]}
    plants = {p["name"]: p for p in rows["plants"]}
    assert controllers["smc-exponential"]["source"].startswith("plug-in omnirobot_example")
    assert controllers["smc"]["source"] == "built-in"
    assert (plants["hovercraft"]["n"], plants["hovercraft"]["m"]) == (3, 4)
    assert (plants["pendulum"]["n"], plants["pendulum"]["m"]) == (1, 1)
    assert rows["failed_plugins"] == {}
    # without the plug-in installed the names are unknown, with the list of what is
    out = cli("run", "--controller", "smc-exponential")
    assert out.returncode == 2 and "\n" not in out.stderr.strip()
    assert "must be one of 'smc', 'asmc-rbf', 'ctc' or 'super-twisting'" in out.stderr


@pytest.mark.slow
def test_plugin_controller_and_plant_run_from_the_cli(plugged):
    out = plugged.cli("run", "--controller", "smc-exponential", "--reference", "rose",
              "--duration", "2", "--json")  # fmt: skip
    assert out.returncode == 0, out.stderr
    exp = json.loads(out.stdout)
    out = plugged.cli("run", "--reference", "rose", "--duration", "2", "--json")
    smc = json.loads(out.stdout)
    # the extra lam S term of the exponential law reaches the rose faster than SMC
    assert exp["x"]["reaching_time"] < smc["x"]["reaching_time"]
    out = plugged.cli("run", "--plant", "hovercraft", "--reference", "astroid", "--duration", "4",
              "--set", "model_error.M=0.2", "--json")  # fmt: skip
    assert out.returncode == 0, out.stderr
    hover = json.loads(out.stdout)
    assert hover["x"]["e_ss"] < 1e-3 and hover["y"]["e_ss"] < 1e-3  # SMC tracks it (mm)
    out = plugged.cli("run", "--plant", "hovercraft", "--controller", "asmc-rbf")
    assert out.returncode == 2
    assert "controller.rbf.form: 'structured' needs a nominal model whose drift has" in out.stderr
    out = plugged.cli("run", "--plant", "hovercraft", "--set", "robot.arm=-1")
    assert out.returncode == 2 and out.stderr.startswith("error: robot.arm: must be > 0 m")
    # a one-coordinate plant runs from Python; a configuration file says so in one line
    out = plugged.cli("run", "--plant", "pendulum")
    assert out.returncode == 2 and "\n" not in out.stderr.strip()
    assert out.stderr.startswith("error: plant.type: 'pendulum' has 1 coordinate(s)")


@pytest.mark.slow
def test_plugin_entries_compile_and_agree_with_python(plugged):
    code = """
    import numpy as np, omnirobot as om
    from omnirobot.sim import engine
    from omnirobot_example.hovercraft import Hovercraft, HovercraftParams
    from omnirobot_example.pendulum import Pendulum
    from omnirobot_example.exponential import ExponentialSMC

    def same(**kw):
        a = om.simulate(**kw, engine="python")
        b = om.simulate(**kw, engine="compiled")
        for f in ("q", "qd", "u", "u_cmd", "s", "z"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
        return b

    noise = om.MeasurementNoise(1e-4, 1e-3)
    # a plug-in controller on the built-in robot, and built-in controllers on plug-in plants
    same(plant=om.OmniRobot(), controller=ExponentialSMC(), reference=om.make_reference("rose"),
         duration=1.0, noise=noise)
    hover = Hovercraft()
    sta = om.SuperTwistingController(Hovercraft(HovercraftParams(M=4.5)))
    r = same(plant=hover, controller=sta, reference=om.make_reference("circle", amplitude=0.5),
             duration=3.0, noise=noise)
    assert r.u.shape[1] == 4 and r.input_names == ("f1", "f2", "f3", "f4")
    # minimum-norm allocation: the thrusts are orthogonal to the null space of G
    q = np.array([0.2, -0.1, 0.7]); a = np.array([1.0, -2.0, 3.0])
    G = hover.input_matrix(q); u = hover.solve_input(q, a)
    assert np.allclose(G @ u, a, atol=1e-12) and abs(np.linalg.svd(G)[2][-1] @ u) < 1e-12
    assert np.allclose(u, np.linalg.pinv(G) @ a, atol=1e-12)
    # the textbook case: RBF-SMC on a one-axis plant, nets fed with the state [q, qdot]
    pend = Pendulum()
    nominal = Pendulum(pend.params.scaled(m=-0.3, b=1.0))
    ref = om.SplineReference([0, 2, 4, 6], [[0], [1], [-1], [0]])
    ctrl = om.AdaptiveRBFSlidingModeController(nominal, form="unstructured", inputs="state",
                                               k=10.0, eta=2.0, gamma=200.0)
    r = same(plant=pend, controller=ctrl, reference=ref, duration=6.0, noise=noise)
    assert r.q.shape == (6001, 1) and r.state_labels[:2] == ["w11", "w12"]
    # the net learns gravity and the 30 % mass error that eta = 2 cannot overpower:
    # measured e_ss 1.3e-3 rad, late RMSE 1.9e-3 rad against SMC's 0.29 and 0.28 rad
    smc = om.simulate(pend, om.SlidingModeController(nominal, k=10.0, eta=2.0), ref, duration=6.0,
                      noise=noise)
    late = slice(3000, None)
    rmse, rmse_smc = (np.sqrt(np.mean(x.e[late] ** 2)) for x in (r, smc))
    assert r.metrics()["theta"]["e_ss"] < 5e-3 and rmse < 0.1 * rmse_smc, (rmse, rmse_smc)
    assert engine.unsupported_reason(pend, ctrl) is None
    print("ok")
    """
    out = plugged.python(textwrap.dedent(code))
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


EXPERIMENT = """
name = "plugins"
references = ["circle", "rose"]
seeds = [0]

[outputs]
figures = false

[[controllers]]
name = "smc"
label = "SMC"
paper = "smc"
set = {{ "controller.type" = "smc" }}

[[controllers]]
name = "exp"
label = "SMC-exp"
paper = "none"
set = {{ "controller.type" = "smc-exponential", "controller.lam" = 5.0 }}

[[controllers]]
name = "sta"
label = "STA"
paper = "none"
set = {{ "controller.type" = "super-twisting" }}

[[conditions]]
name = "nominal"
label = "Nominal"
description = "no noise"
paper = "nominal"

[base.simulation]
duration = {duration}
"""

STUDY = """
name = "plugin-study"
base = { simulation = { duration = 1.0 } }
repetitions = 2
keep = ["e_ss", "rmse"]

[[axes]]
key = "controller"
values = ["smc", "smc-exponential", "super-twisting"]

[[axes]]
key = "plant.type"
values = ["omni", "hovercraft"]
"""


@pytest.mark.slow
def test_experiments_and_studies_take_plugin_entries(plugged, tmp_path):
    exp = tmp_path / "plugins.toml"
    exp.write_text(EXPERIMENT.format(duration=1.0))
    out = plugged.cli("reproduce", str(exp), "--out", str(tmp_path / "exp"), "--no-figures")
    assert out.returncode == 0, out.stderr
    import pandas as pd

    summary = pd.read_csv(tmp_path / "exp" / "tables" / "summary.csv")
    assert set(summary["controller_type"]) == {"smc", "smc-exponential", "super-twisting"}
    assert (summary["status"] == "ok").all() and len(summary) == 2 * 3 * 3  # refs x laws x axes
    study = tmp_path / "study.toml"
    study.write_text(STUDY)
    out = plugged.cli("study", str(study), "--out", str(tmp_path / "st"))
    assert out.returncode == 0, out.stderr
    rows = pd.read_parquet(tmp_path / "st" / "results.parquet")
    assert len(rows) == 12 and (rows["status"] == "ok").all()
    assert set(rows["plant.type"]) == {"omni", "hovercraft"}


def test_a_broken_plugin_is_named_and_the_rest_works(site, tmp_path):
    broken = tmp_path / "broken"
    dist = broken / "broken_plugin-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[omnirobot.controllers]\nbroken-law = broken_plugin:SPEC\n"
    )
    (broken / "broken_plugin.py").write_text("raise ImportError('numba kernel missing')\n")
    env = _env(site, broken)
    out = cli("list", "--json", env=env)
    assert out.returncode == 0, out.stderr
    failed = json.loads(out.stdout)["failed_plugins"]
    assert "broken-law" in failed and "ImportError: numba kernel missing" in failed["broken-law"]
    out = cli("run", "--controller", "smc-exponential", "--duration", "0.5", env=env)
    assert out.returncode == 0, out.stderr  # the working plug-in still works
    out = cli("run", "--controller", "broken-law", env=env)
    assert out.returncode == 2
    line = out.stderr.strip()
    assert "\n" not in line and "'smc-exponential'" in line
    assert "plug-ins that failed to load: broken-law (broken_plugin:SPEC: ImportError" in line


CLASHING = """
from typing import Literal, NamedTuple

import numpy as np

from omnirobot.control.base import Controller
from omnirobot.registry import ControllerSpec
from omnirobot.schema import NonNegativeVec3, Table, setting


class ClashConfig(Table):
    type: Literal["clash"] = setting("clash", doc="Type.", allowed="'clash'")
    # SMC's eta has the default (20, 20, 20): the same name with another default clashes
    eta: NonNegativeVec3 = setting(factory=lambda: [1.0, 1.0, 1.0], doc="Gain.",
                                   allowed="three numbers >= 0")


def law(t, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot):
    for i in range(a.shape[0]):
        a[i] = 0.0
        s[i] = 0.0


class Clash(Controller):
    def law_params(self):
        return (np.zeros(1),)

    def describe(self):
        return {"type": "clash"}


SPEC = ControllerSpec(name="clash", cls=Clash, config=ClashConfig, law=law)
"""


def test_a_plugin_whose_fields_clash_is_left_out_and_named(site, tmp_path):
    folder = tmp_path / "clash"
    dist = folder / "clash_plugin-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: clash-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[omnirobot.controllers]\nclash = clash_plugin:SPEC\n")
    (folder / "clash_plugin.py").write_text(CLASHING)
    env = _env(site, folder)
    out = cli("list", "--json", env=env)
    assert out.returncode == 0, out.stderr
    failed = json.loads(out.stdout)["failed_plugins"]
    assert "clash" in failed and "['eta'] differ from those of controller 'smc'" in failed["clash"]
    out = cli("run", "--controller", "clash", env=env)
    assert out.returncode == 2 and "plug-ins that failed to load: clash (field(s)" in out.stderr
    out = cli("run", "--controller", "smc-exponential", "--duration", "0.3", env=env)
    assert out.returncode == 0, out.stderr  # the others keep working
