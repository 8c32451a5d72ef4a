"""Plugins (reference 4.1): a planner, a sensor and a target motion model that another
package declares as entry points run in a scenario that names them, as built-ins do; a
plugin that does not load, or breaks its kind's contract, is one line naming it.

The example package (examples/plugins) is made visible as an installed distribution is:
a ``*.dist-info`` folder with its METADATA and entry_points.txt (written here from its
pyproject.toml) on sys.path, where importlib.metadata finds it."""

import re
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import yaml

import safetrack
from safetrack import registry
from safetrack.cli import main
from safetrack.config import ModelConfig, load_scenario
from safetrack.models import SystemModel
from safetrack.models.sensors import check_sensor, make_pair_sensor
from safetrack.planning.candidates import closed_loop_inputs

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "plugins"
SCENARIO = EXAMPLE / "scenario.yaml"


def install(site: Path, name: str, entry_points: dict[str, dict[str, str]]) -> None:
    """A distribution's metadata in ``site``, as pip would leave it."""
    info = site / f"{name.replace('-', '_')}-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1.0\n")
    lines = []
    for group, entries in entry_points.items():
        lines += [f"[{group}]", *(f"{key} = {value}" for key, value in entries.items()), ""]
    (info / "entry_points.txt").write_text("\n".join(lines))


@pytest.fixture
def site(tmp_path, monkeypatch):
    """A folder on sys.path for distributions' metadata; the plugins found again."""
    folder = tmp_path / "site"
    folder.mkdir()
    monkeypatch.syspath_prepend(str(folder))  # (also invalidates the import caches)
    registry.forget_plugins()
    yield folder
    registry.forget_plugins()
    for module in [m for m in sys.modules if m.split(".")[0] == "safetrack_plugins"]:
        del sys.modules[module]


@pytest.fixture
def example(site, monkeypatch):
    """The example package installed: its code on sys.path, its entry points in site."""
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    install(site, project["name"], project["entry-points"])
    monkeypatch.syspath_prepend(str(EXAMPLE / "src"))
    return project["entry-points"]


def test_the_example_declares_one_plugin_of_each_kind(example):
    assert set(example) == set(registry.GROUPS.values())
    assert registry.kinds("planner")[-1] == "nearest-target"
    assert registry.kinds("sensor")[-1] == "axis_relative"
    assert registry.kinds("motion")[-1] == "damped_velocity"


def expected_decision(robots, targets, candidates):
    """nearest-target's rule, written out robot by robot: the candidate that leaves the
    robot closest to its nearest target."""
    controls = np.zeros_like(robots)
    for i, robot in enumerate(robots):
        goal = min(targets, key=lambda target: float(np.hypot(*(target - robot))))
        controls[i] = min(candidates, key=lambda u: float(np.hypot(*(robot + u - goal))))
    return controls


def test_a_scenario_naming_every_plugin_runs_with_them(example, tmp_path, capsys):
    scenario = load_scenario(SCENARIO, steps=4)
    model = SystemModel.from_config(scenario.model, scenario.dt)
    # The parts the run is built from are the plugins', with the parameters their code says.
    assert type(model.robot_sensor).__name__ == "AxisRelative"
    std = scenario.model.relative.std0
    np.testing.assert_allclose(
        model.robot_sensor.noise_variances(np.ones((1, 2))), [[std**2, 9 * std**2]]
    )
    rho = np.exp(-scenario.dt / 5.0)
    np.testing.assert_allclose(np.diag(model.target_motion.A), [1, 1, rho, rho])

    out = tmp_path / "out"
    assert main(["run", str(SCENARIO), "--steps", "4", "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    result = safetrack.load_run(out)
    assert result.est_targets.shape == (5, 5, 4)  # the damped model's (p, v) state
    assert np.all(np.isfinite(result.est_robots)) and np.all(np.isfinite(result.robot_cov))
    candidates = closed_loop_inputs(scenario.planner.candidates, scenario.robots.u_max)
    for t in range(1, 5):  # every decision is nearest-target's, on the belief it saw
        robots = result.planned_on(t)[0]
        targets = (result.posterior0.target_mean if t == 1 else result.est_targets[t - 1])[:, :2]
        np.testing.assert_array_equal(
            result.u_des[t - 1], expected_decision(robots, targets, candidates), err_msg=t
        )
    assert np.any(result.u_des != 0)  # the robots did pursue


def test_the_plugin_sensor_serves_the_targets_too_and_shows(example, tmp_path, capsys):
    data = yaml.safe_load(SCENARIO.read_text())
    data["model"] = {"target_sensor": "axis_relative", "robot_sensor": "range_bearing"}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    args = ["run", str(path), "--steps", "2", "--out", str(out), "--quiet", "--no-animation"]
    assert main(args) == 0
    assert main(["show", str(path)]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["model"]["target_sensor"] == "axis_relative"
    assert shown["planner"]["kind"] == "nearest-target"


def test_every_sensor_meets_the_contract_check(example):
    model = ModelConfig()
    for name in registry.kinds("sensor"):
        assert check_sensor(make_pair_sensor(name, model)) is None, name


def test_unknown_kinds_list_the_plugins_among_the_choices(example, tmp_path, capsys):
    data = yaml.safe_load(SCENARIO.read_text())
    for block, key, label, known in (
        ("planner", "kind", "planner", "greedy, random, exhaustive, nlp, nlp-bounded, "),
        ("model", "robot_sensor", "sensor", "relative, range_bearing, range_only, bearing_only, "),
        ("model", "target_model", "target motion model", "random_walk, constant_velocity, "),
    ):
        bad = {**data, block: {**data[block], key: "magic"}}
        path = tmp_path / f"{key}.yaml"
        path.write_text(yaml.safe_dump(bad))
        assert main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
        err = capsys.readouterr().err
        plugin = {"planner": "nearest-target", "sensor": "axis_relative"}.get(label)
        expected = f"{block}.{key}: unknown {label} 'magic'; known: {known}"
        assert err.count("\n") == 1 and expected + (plugin or "damped_velocity") in err, err
    assert not (tmp_path / "o").exists()


BROKEN = {
    "safetrack.planners": {"broken": "safetrack_no_such_module:Planner"},
    "safetrack.sensors": {"not-a-sensor": "safetrack_plugins.planner:NearestTargetPlanner"},
    "safetrack.motions": {"not-a-motion": "safetrack_plugins.sensor:axis_relative"},
}


def test_a_broken_plugin_harms_only_the_scenarios_naming_it(example, site, tmp_path, capsys):
    install(site, "broken-plugins", BROKEN)
    registry.forget_plugins()
    assert load_scenario("paper-n4m5").planner.kind == "greedy"  # built-ins never look
    assert load_scenario(SCENARIO).planner.kind == "nearest-target"  # nor the others
    data = yaml.safe_load(SCENARIO.read_text())
    cases = [
        (
            {"planner": {"kind": "broken"}},
            "planner.kind: planner 'broken': its plugin, entry point 'broken = "
            "safetrack_no_such_module:Planner' in safetrack.planners of broken-plugins, "
            "failed to load: ModuleNotFoundError: No module named 'safetrack_no_such_module'",
        ),
        (
            {"model": {"robot_sensor": "not-a-sensor"}},
            "sensor 'not-a-sensor' (entry point 'not-a-sensor = "
            "safetrack_plugins.planner:NearestTargetPlanner' in safetrack.sensors of "
            "broken-plugins): its factory returned NearestTargetPlanner, not a PairSensor",
        ),
        (
            {"model": {"target_model": "not-a-motion"}},
            "target motion model 'not-a-motion' (entry point 'not-a-motion = "
            "safetrack_plugins.sensor:axis_relative' in safetrack.motions of broken-plugins): "
            "factory(std, dt) failed: TypeError: axis_relative() takes 1 positional argument",
        ),
    ]
    for k, (blocks, message) in enumerate(cases):
        path = tmp_path / f"{k}.yaml"
        path.write_text(yaml.safe_dump({**data, **blocks}))
        out = tmp_path / f"out{k}"
        assert main(["run", str(path), "--steps", "1", "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert message in err, err
        assert not out.exists()


def test_two_plugins_declaring_one_name_are_refused(example, site):
    install(site, "other-plugins", {"safetrack.planners": {"nearest-target": "other:Planner"}})
    registry.forget_plugins()
    with pytest.raises(ValueError, match="'nearest-target' is declared by more than one plugin"):
        registry.check("planner", "nearest-target")


def test_a_plugin_cannot_replace_a_built_in(site, tmp_path):
    install(site, "shadow", {"safetrack.planners": {"greedy": "safetrack_no_such_module:X"}})
    registry.forget_plugins()
    assert registry.kinds("planner").count("greedy") == 1
    assert registry.check("planner", "greedy") == "greedy"


def test_a_plugin_planners_decision_is_checked(example, site, tmp_path, capsys):
    module = tmp_path / "wrong_planners.py"
    module.write_text(
        "import numpy as np\n"
        "from safetrack_plugins.planner import NearestTargetPlanner\n"
        "class Short(NearestTargetPlanner):\n"
        "    def choose(self, problem, rng):\n"
        "        r = super().choose(problem, rng)\n"
        "        return type(r)(**{**r.__dict__, 'controls': r.controls[:-1]})\n"
        "class NotFinite(NearestTargetPlanner):\n"
        "    def choose(self, problem, rng):\n"
        "        r = super().choose(problem, rng)\n"
        "        return type(r)(**{**r.__dict__, 'controls': r.controls * np.nan})\n"
    )
    sys.path.insert(0, str(tmp_path))
    try:
        install(
            site,
            "wrong-planners",
            {
                "safetrack.planners": {
                    "short": "wrong_planners:Short",
                    "nan": "wrong_planners:NotFinite",
                }
            },
        )
        registry.forget_plugins()
        data = yaml.safe_load(SCENARIO.read_text())
        for kind, message in (
            ("short", "returned float64 controls of shape (3, 2) for 4 robots"),
            ("nan", "returned controls that are not finite"),
        ):
            path = tmp_path / f"{kind}.yaml"
            path.write_text(yaml.safe_dump({**data, "planner": {"kind": kind}}))
            out = tmp_path / f"out-{kind}"
            assert main(["run", str(path), "--steps", "1", "--out", str(out), "--quiet"]) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and f"planner '{kind}' (entry point" in err, err
            assert message in err, err
            assert not out.exists()
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("wrong_planners", None)


def broken_sensors():
    """AxisRelative (the example's) with one promise of the contract broken each."""
    sys.path.insert(0, str(EXAMPLE / "src"))
    try:
        from safetrack_plugins.sensor import AxisRelative
    finally:
        sys.path.remove(str(EXAMPLE / "src"))

    class WrongInformation(AxisRelative):
        def information(self, delta):
            return 2 * super().information(delta)

    class Lopsided(AxisRelative):
        linear, position_independent = False, False

        def information(self, delta):
            return super().information(delta) * (1 + np.tanh(delta[..., :1, None]))

        def noise_variances(self, delta):
            return super().noise_variances(delta) / (1 + np.tanh(delta[..., :1]))

    class ClaimsIsotropy(AxisRelative):
        isotropic = True

        def weight(self, d2):
            return 1 / self.std_x**2 + 0 * d2

    class WrongShape(AxisRelative):
        def h(self, delta):
            return super().h(delta)[..., :1]

    class Negative(AxisRelative):
        def noise_variances(self, delta):
            return -super().noise_variances(delta)

    class Raises(AxisRelative):
        def jacobian(self, delta):
            raise RuntimeError("no\njacobian")

    cases = [
        (WrongInformation, "information is not H^T R^-1 H"),
        (Lopsided, "information(-delta) differs from information(delta)"),
        (ClaimsIsotropy, "isotropic, but information is not weight(d^2) I2"),
        (WrongShape, "h of 3 offsets has shape (3, 1), not (3, 2)"),
        (Negative, "noise_variances must be positive"),
        (Raises, "RuntimeError: no jacobian"),
    ]
    return [(kind(0.3, 0.9), message) for kind, message in cases]


def test_the_sensor_check_finds_each_broken_promise():
    cases = broken_sensors()
    assert check_sensor(type(cases[0][0]).__mro__[1](0.3, 0.9)) is None  # the example's own
    for sensor, message in cases:
        assert message in (check_sensor(sensor) or "none"), type(sensor).__name__


BAD_PARTS = """
import numpy as np
from safetrack.models.motion import TargetMotion
from safetrack_plugins.sensor import AxisRelative

def three_states(std, dt):
    return TargetMotion("x", np.eye(3), np.eye(3))

def negative_noise(std, dt):
    return TargetMotion("x", np.eye(2), -np.eye(2))

def wrong_information(model):
    class Wrong(AxisRelative):
        def information(self, delta):
            return 2 * super().information(delta)
    return Wrong(0.3, 0.9)
"""


def test_a_plugins_parts_are_checked_when_built(example, site, tmp_path, monkeypatch):
    (tmp_path / "bad_parts.py").write_text(BAD_PARTS)
    monkeypatch.syspath_prepend(str(tmp_path))
    install(
        site,
        "bad-parts",
        {
            "safetrack.motions": {
                "three": "bad_parts:three_states",
                "negative": "bad_parts:negative_noise",
            },
            "safetrack.sensors": {"wrong": "bad_parts:wrong_information"},
            "safetrack.planners": {"sensor-class": "safetrack_plugins.sensor:AxisRelative"},
        },
    )
    registry.forget_plugins()
    from safetrack.errors import InputError
    from safetrack.planning import get_planner

    for key, value, message in (
        ("target_model", "three", "A and Q must be 2 x 2 (position) or 4 x 4"),
        ("target_model", "negative", "Q must be symmetric positive semi-definite"),
        ("robot_sensor", "wrong", "information is not H^T R^-1 H"),
    ):
        config = ModelConfig.model_validate({key: value})  # the names validate: they load
        with pytest.raises(InputError, match=re.escape(message)):
            SystemModel.from_config(config)
    planner = load_scenario(SCENARIO).planner.model_copy(update={"kind": "sensor-class"})
    with pytest.raises(InputError, match="names <class .*AxisRelative'>, not a subclass of"):
        get_planner(planner)
    sys.modules.pop("bad_parts", None)


def test_plugins_are_looked_up_only_for_a_name_that_is_not_built_in(site, monkeypatch):
    """Metadata that cannot be read harms only a scenario naming a plugin."""
    import importlib.metadata

    def unreadable(**_):
        raise OSError("a broken METADATA")

    monkeypatch.setattr(importlib.metadata, "entry_points", unreadable)
    registry.forget_plugins()
    assert load_scenario("paper-n4m5").model.robot_sensor == "relative"
    data = yaml.safe_load(SCENARIO.read_text())
    from safetrack.config import Scenario, validate
    from safetrack.errors import InputError

    with pytest.raises(InputError) as raised:
        validate(Scenario, data, "s.yaml")
    assert str(raised.value) == (
        "s.yaml: model.target_model: cannot read the installed plugins' entry points "
        "(OSError: a broken METADATA) (and 2 more)"
    )
