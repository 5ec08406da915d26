"""omnirobot tune: gain tuning with Optuna (docs/tuning.md).

Tiny budgets: every run here is 1-3 s of simulated time, a trial one or two runs.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from ci_policy import needs_optuna
from cli_process import cli, cli_in

from omnirobot.errors import ConfigError
from omnirobot.experiments.study import open_backend
from omnirobot.experiments.tune import (
    aggregate,
    choose_best,
    metric_column,
    parse_tuning,
    run_tuning,
    shipped_tunings,
)

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

# CTC with the exact model on a unit step: e'' + kd e' + kp e = 0 with e(0) = -1,
# e'(0) = 0, so ISE_x = 1/(2 kd) + kd/(2 kp) (docs/tuning.md §8), convex in kd > 0 with
# its minimum 1/sqrt(kp) at kd = sqrt(kp): 0.1 at kd = 10 for kp = 100
CONVEX = """
name = "convex"
seed = 0
trials = 20
startup_trials = 6
[base.simulation]
duration = 3.0
[base.controller]
type = "ctc"
kp = 100.0
[base.reference]
type = "step"
[[params]]
key = "controller.kd"
low = 1.0
high = 100.0
log = true
[[objectives]]
metric = "x.ise"
"""

# two scenarios (circle, rose) of 1 s, a tied SMC gain, a peak-voltage constraint
TINY = """
name = "tiny"
seed = 3
trials = 4
startup_trials = 2
[base.simulation]
duration = 1.0
[base.controller]
type = "smc"
[scenarios]
seeds = [0]
[[scenarios.axes]]
key = "reference"
values = ["circle", "rose"]
[[params]]
key = "controller.k"
low = 2.0
high = 80.0
log = true
[[params]]
key = "controller.eta.2"
low = 1.0
high = 40.0
[[objectives]]
metric = ["x.rmse", "y.rmse"]
[[constraints]]
metric = "physical.u_peak"
max = 150.0
"""


def _tuning(text: str, **changes):
    data = tomllib.loads(text)
    data.update(changes)
    return parse_tuning(data)


def _trials(path: Path) -> list[dict[str, str]]:
    with open(path / "trials.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def backend():
    b = open_backend("local", workers=1)
    yield b
    b.close()


def test_aggregates_follow_their_definitions():
    v = np.array([5.0, 1.0, 4.0, 2.0, 3.0])
    assert aggregate(v, "mean") == 3.0
    assert aggregate(v, "worst") == 5.0
    assert aggregate(v, "worst", "maximize") == 1.0
    # CVaR at 0.4 of 5 values: the mean of the worst 2 (largest when minimising)
    assert aggregate(v, "cvar", alpha=0.4) == 4.5
    assert aggregate(v, "cvar", "maximize", alpha=0.4) == 1.5
    # alpha n = 1.5: the worst ceil(1.5) = 2 values
    assert aggregate(v, "cvar", alpha=0.3) == 4.5
    assert aggregate(v, "quantile", q=0.75) == 4.0
    assert aggregate(v, "quantile", "maximize", q=0.75) == 2.0
    assert math.isnan(aggregate([1.0, math.nan], "mean"))


def test_metric_names_are_those_of_metrics_json():
    assert metric_column("x.rmse") == "rmse_x"
    assert metric_column("phi.e_ss") == "e_ss_phi"
    assert metric_column("physical.u_peak") == "u_peak"
    assert metric_column("physical.energy") == "energy_J"
    assert metric_column("control.energy") == "energy"
    assert metric_column("control.max_abs.2") == "max_abs_u3"
    for bad in ("x.nope", "rmse", "control.max_abs.3", "physical.u_max", "z.rmse"):
        assert metric_column(bad) is None


@pytest.mark.slow
@needs_optuna
def test_known_optimum_found_within_budget(tmp_path, backend):
    """TPE finds the minimum of the closed-form ISE(kd) within 20 trials."""
    spec = _tuning(CONVEX)
    res = run_tuning(spec, tmp_path / "t", backend=backend, figures=False)
    assert res.ran == 20 and res.failed == 0
    kd = res.best["params"]["controller.kd"]
    ise = res.best["values"][0]
    # the sampled-data loop (1 ms, held input) differs from the continuous closed form
    # by 0.2 % at kd = 8 ... 12.5 (measured: 0.09994 at kd = 10); within 1 % of the
    # minimum 0.1 the closed form confines kd to [8.7, 11.5], so [8, 12.5] leaves room
    # for that 0.2 %
    assert ise <= 0.101
    assert 8.0 <= kd <= 12.5
    # the closed form at the tuned gain, to the same 0.5 % (model vs sampled loop)
    assert ise == pytest.approx(1 / (2 * kd) + kd / 200, rel=5e-3)
    # best.toml is a run configuration that `omnirobot run --config` accepts
    proc = cli_in("run", "--config", str(tmp_path / "t" / "best.toml"), "--json")
    assert proc.returncode == 0, proc.stderr
    assert '"ise"' in proc.stdout
    best = tomllib.loads((tmp_path / "t" / "best.toml").read_text())
    assert best["controller"]["kd"] == [kd, kd, kd]


@pytest.mark.slow
@needs_optuna
def test_same_seed_same_trials_and_resume_repeats_none(tmp_path, backend):
    spec = _tuning(TINY)
    a = run_tuning(spec, tmp_path / "a", backend=backend, figures=False)
    assert a.ran == 4 and a.failed == 0
    b = run_tuning(spec, tmp_path / "b", backend=backend, trials=2, figures=False)
    assert b.ran == 2
    again = run_tuning(spec, tmp_path / "b", backend=backend, trials=2, figures=False)
    assert again.ran == 0 and again.done_before == 2  # nothing repeated
    c = run_tuning(spec, tmp_path / "b", backend=backend, figures=False)
    assert c.ran == 2 and c.done_before == 2
    rows_a, rows_b = _trials(tmp_path / "a"), _trials(tmp_path / "b")
    assert [r["number"] for r in rows_b] == ["0", "1", "2", "3"]
    keys = ["controller.k", "controller.eta.2", "x.rmse + y.rmse", "constraint physical.u_peak"]
    assert [[r[k] for k in keys] for r in rows_a] == [[r[k] for k in keys] for r in rows_b]
    # another seed: other trials
    d = run_tuning(_tuning(TINY, seed=4), tmp_path / "d", backend=backend, figures=False)
    assert d.ran == 4
    assert [r["controller.k"] for r in _trials(tmp_path / "d")] != [
        r["controller.k"] for r in rows_a
    ]
    # the held-out runs are other seeds than the tuning's
    assert spec.heldout.seeds == [1] and spec.scenarios.seeds == [0]
    held = _trials(tmp_path / "a")
    assert (tmp_path / "a" / "heldout.csv").is_file() and held
    # a file changed in what determines the trials is refused on the same storage
    with pytest.raises(ConfigError, match="different tuning"):
        run_tuning(_tuning(TINY, seed=5), tmp_path / "a", backend=backend, figures=False)


@needs_optuna
def test_diverging_trial_is_failed_with_its_reason(tmp_path, backend):
    text = TINY.replace('key = "controller.eta.2"\nlow = 1.0\nhigh = 40.0',
                        'key = "simulation.divergence_limit"\nchoices = [0.5, 1e6]')  # fmt: skip
    spec = _tuning(text, sampler="random", trials=6)
    res = run_tuning(spec, tmp_path / "t", backend=backend, figures=False)
    rows = _trials(tmp_path / "t")
    failed = [r for r in rows if r["state"] == "FAIL"]
    ok = [r for r in rows if r["state"] == "COMPLETE"]
    assert failed and ok and res.failed == len(failed)
    assert all(r["simulation.divergence_limit"] == "0.5" for r in failed)
    assert all("diverged" in r["fail_reason"] for r in failed)
    assert "## Failed trials" in (tmp_path / "t" / "tuning.md").read_text()


@needs_optuna
def test_several_objectives_write_the_pareto_front(tmp_path, backend):
    text = TINY + '\n[[objectives]]\nmetric = "physical.u_peak"\n'
    spec = _tuning(text, trials=6)
    assert spec.sampler == "nsga2"
    res = run_tuning(spec, tmp_path / "t", backend=backend, figures=True)
    files = sorted(p.name for p in (tmp_path / "t" / "pareto").iterdir())
    assert files and len(files) == len(res.pareto)
    front = [tuple(p["values"]) for p in res.pareto]
    for v in front:  # no point of the front dominates another
        assert not any(w != v and w[0] <= v[0] and w[1] <= v[1] for w in front)
    assert (tmp_path / "t" / "figures" / "pareto.png").is_file()
    assert "Held-out" in (tmp_path / "t" / "tuning.md").read_text()
    # the web app's folder browser lists a tuning folder: its Pareto front first
    from omnirobot.app.studies import open_study

    folder = open_study(tmp_path / "t")
    assert folder.kind == "tuning" and folder.figures[0] == "figures/pareto.png"
    assert folder.tables[0] == "tuning.md" and "trials.csv" in folder.tables
    assert folder.summary.startswith("tuning tiny")


def test_choose_best_is_the_normalised_compromise():
    class T:
        def __init__(self, n, v):
            self.number, self.values = n, v

    front = [T(0, [0.0, 10.0]), T(1, [4.0, 4.0]), T(2, [10.0, 0.0])]
    assert choose_best(front, ["minimize", "minimize"]).number == 1
    assert choose_best([T(0, [2.0]), T(1, [1.0])], ["minimize"]).number == 1


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ('key = "controller.kd"', 'key = "controller.nope"'),
        ("low = 1.0\nhigh = 100.0", "low = 5.0\nhigh = 5.0"),
        ("low = 1.0\nhigh = 100.0\nlog = true", "low = -1.0\nhigh = 100.0\nlog = true"),
        ('metric = "x.ise"', 'metric = "x.isee"'),
    ],
)
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, change, message):
    old, new = change, message
    path = tmp_path / "bad.toml"
    path.write_text(CONVEX.replace(old, new))
    out = tmp_path / "out"
    proc = cli_in("tune", str(path), "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    expected = {
        "controller.nope": "params[0].key",
        "low = 5.0": "empty range",
        "low = -1.0": "log range needs low > 0",
        "x.isee": "objectives[0].metric: unknown metric",
    }
    assert next(v for k, v in expected.items() if k in new) in lines[0]
    assert not out.exists()


@needs_optuna
def test_unreachable_storage_is_one_line_exit_2_nothing_written(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(CONVEX)
    out = tmp_path / "out"
    proc = cli("tune", str(path), "--out", str(out), "--storage",
               "postgresql://nobody@127.0.0.1:1/x")  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --storage: cannot open")
    assert not out.exists()


def test_list_names_the_shipped_tunings():
    names = shipped_tunings()
    assert {"fair-smc", "fair-asmc-rbf", "fair-super-twisting"} <= set(names)
    proc = cli_in("tune", "--list")
    assert proc.returncode == 0
    assert all(n in proc.stdout for n in names)


@pytest.mark.parametrize("name", ["fair-smc", "fair-asmc-rbf", "fair-super-twisting"])
def test_shipped_tunings_have_the_same_budget_and_scores(name):
    from omnirobot.experiments.tune import load_tuning

    spec = load_tuning(name)
    ref = load_tuning("fair-smc")
    assert spec.trials == ref.trials and spec.sampler == ref.sampler
    assert [o.resolved() for o in spec.objectives] == [o.resolved() for o in ref.objectives]
    assert [c.resolved() for c in spec.constraints] == [c.resolved() for c in ref.constraints]
    assert spec.scenarios.resolved()["axes"] == ref.scenarios.resolved()["axes"]
    assert spec.heldout.resolved()["axes"] == ref.heldout.resolved()["axes"]


@needs_optuna
def test_tune_compare_runs_the_tuned_controllers_on_the_heldout_design(tmp_path, backend):
    from omnirobot.analysis.fair import compare_tunings, write_fair_comparison

    text = TINY.replace('[[params]]\nkey = "controller.eta.2"\nlow = 1.0\nhigh = 40.0\n', "")
    dirs = []
    for ctrl in ("smc", "super-twisting"):
        body = text.replace('type = "smc"', f'type = "{ctrl}"')
        spec = _tuning(body, name=f"t-{ctrl}", trials=2)
        run_tuning(spec, tmp_path / ctrl, backend=backend, figures=False)
        dirs.append(tmp_path / ctrl)
    cmp = compare_tunings(dirs, tmp_path / "cmp", backend=backend, n_boot=200)
    files = write_fair_comparison(cmp, tmp_path / "cmp")
    assert {r["controller"] for r in cmp.summary} == {"t-smc", "t-super-twisting"}
    # the held-out design of TINY: 2 references x seed 1, per controller
    assert cmp.n_runs == 4 and cmp.pairs[0]["n"] == 2
    assert cmp.summary[0]["controller"] in cmp.answer and all(p.is_file() for p in files)
    # the scores are those of the tunings' own held-out re-evaluation
    for row in cmp.summary:
        name = row["controller"].removeprefix("t-")
        with open(tmp_path / name / "heldout.csv", newline="") as fh:
            held = next(csv.DictReader(fh))
        # same runs, same configuration: the same mean to the last digits printed (%.17g)
        assert row["mean x.rmse + y.rmse"] == pytest.approx(
            float(held["x.rmse + y.rmse (held-out)"]), rel=1e-12
        )
    # tunings on different bases are refused

    shutil.copytree(dirs[1], tmp_path / "other")
    meta = json.loads((tmp_path / "other" / "tuning.json").read_text())
    meta["name"] = "t-other"
    (tmp_path / "other" / "tuning.json").write_text(json.dumps(meta))
    best = (tmp_path / "other" / "best.toml").read_text()
    assert "duration = 1.0\n" in best
    (tmp_path / "other" / "best.toml").write_text(
        best.replace("duration = 1.0\n", "duration = 1.5\n")
    )
    with pytest.raises(ConfigError, match="differs from .* in simulation.duration"):
        compare_tunings([dirs[0], tmp_path / "other"], tmp_path / "cmp2", backend=backend)


@needs_optuna
def test_fresh_never_removes_what_a_tuning_did_not_write(tmp_path, backend):
    """issue 14 item 2: ``tune --fresh`` removed best.toml, trials.csv and whole
    ``figures/`` and ``pareto/`` folders of any folder; in a folder without tuning.json
    it is refused (and a tuning's names are refused without --fresh too), nothing
    removed; in a tuning's folder the user's other files stay."""
    mine = tmp_path / "mine"
    (mine / "figures").mkdir(parents=True)
    (mine / "figures" / "plot.png").write_bytes(b"png")
    (mine / "best.toml").write_text("mine = 1\n")
    (mine / "notes.md").write_text("keep")
    before = sorted(str(p.relative_to(mine)) for p in mine.rglob("*"))
    for fresh in (True, False):
        with pytest.raises(ConfigError, match="no tuning.json"):
            run_tuning(_tuning(CONVEX), mine, backend=backend, trials=1, fresh=fresh)
        assert sorted(str(p.relative_to(mine)) for p in mine.rglob("*")) == before
    assert (mine / "best.toml").read_text() == "mine = 1\n"
    path = tmp_path / "t.toml"
    path.write_text(CONVEX)
    proc = cli_in("tune", str(path), "--out", str(mine), "--fresh")
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith(f"error: --fresh: {mine} holds best.toml, figures, notes.md")
    assert sorted(str(p.relative_to(mine)) for p in mine.rglob("*")) == before

    out = tmp_path / "tuned"
    run_tuning(_tuning(CONVEX), out, backend=backend, trials=2, figures=False)
    (out / "notes.md").write_text("keep")
    again = run_tuning(_tuning(CONVEX), out, backend=backend, trials=2, figures=False, fresh=True)
    assert again.done_before == 0 and again.ran == 2  # started over
    assert (out / "notes.md").read_text() == "keep" and (out / "best.toml").exists()
