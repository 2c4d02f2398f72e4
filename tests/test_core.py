"""Core types, config loading and the registry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mono_ssl import ConfigError, Estimate, MeasurementError, RangeMeasurement, build_backend, load_config
from mono_ssl.config import Param, parse_config_text, parse_params
from mono_ssl.geometry import interpolate_poses, multilaterate, sensor_positions
from mono_ssl.registry import Configurable, build, names, register, unregister


def test_measurement_sensor_position_rotates_offset():
    m = RangeMeasurement(0.0, (1.0, 2.0, math.pi / 2), 3.0, 0.1, sensor_offset=(0.1, 0.0))
    np.testing.assert_allclose(m.sensor_position, [1.0, 2.1], atol=1e-12)


def test_measurement_is_immutable():
    m = RangeMeasurement(0.0, (0, 0, 0), 1.0, 0.1)
    with pytest.raises(AttributeError):
        m.range = 2.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"range": float("nan")}, "range must be finite"),
        ({"range": float("inf")}, "range must be finite"),
        ({"range": -0.5}, "range must be >= 0 m, got -0.5"),
        ({"sigma": 0.0}, "sigma must be finite and > 0 m, got 0.0"),
        ({"sigma": float("nan")}, "sigma must be finite and > 0 m, got nan"),
        ({"robot_pose": (0.0, float("nan"), 0.0)}, "robot_pose must be finite"),
        ({"robot_pose": (0.0, 0.0)}, "robot_pose must have 3 elements"),
        ({"time": float("inf")}, "time must be finite"),
        ({"landmark": 1.5}, "landmark must be an int or a str"),
    ],
)
def test_measurement_rejects_bad_input(kwargs, message):
    base = {"time": 0.0, "robot_pose": (0.0, 0.0, 0.0), "range": 1.0, "sigma": 0.1}
    base.update(kwargs)
    with pytest.raises(MeasurementError, match=message.replace("(", r"\(").replace(")", r"\)")):
        RangeMeasurement(**base)


def test_estimate_arrays_are_read_only_copies():
    pos = np.array([1.0, 2.0])
    est = Estimate(pos, np.eye(2), 0.0)
    pos[0] = 5.0
    assert est.position[0] == 1.0
    with pytest.raises(ValueError):
        est.position[0] = 3.0
    assert est.error_to((4.0, 6.0)) == pytest.approx(5.0)


def test_sensor_positions_vectorised_matches_scalar():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, np.pi]])
    np.testing.assert_allclose(sensor_positions(poses, (0.5, 0.0)), [[0.5, 0.0], [0.5, 1.0]], atol=1e-12)


def test_interpolate_poses_wraps_heading():
    times = np.array([0.0, 1.0])
    poses = np.array([[0.0, 0.0, np.pi - 0.1], [1.0, 0.0, -np.pi + 0.1]])
    mid = interpolate_poses(times, poses, 0.5)
    assert mid[0] == pytest.approx(0.5)
    assert abs(abs(mid[2]) - np.pi) < 1e-9  # through pi, not through 0


def test_multilateration_exact_and_collinear_flag():
    rng = np.random.default_rng(0)
    sensors = rng.uniform(-3, 3, size=(10, 2))
    truth = np.array([1.3, -0.7])
    ranges = np.linalg.norm(sensors - truth, axis=1)
    result = multilaterate(sensors, ranges)
    assert result.ok
    np.testing.assert_allclose(result.position, truth, atol=1e-9)
    line = np.column_stack([np.linspace(0, 3, 10), np.zeros(10)])
    assert not multilaterate(line, np.linalg.norm(line - truth, axis=1)).ok


def test_config_error_names_key_line_and_choices(tmp_path):
    path = tmp_path / "b.yaml"
    path.write_text("type: ekf\ninitial_position: [1, 1]\nbogus: 3\n")
    cfg = load_config(path)
    with pytest.raises(ConfigError, match=r"b\.yaml:3: unknown key 'bogus' for type 'ekf'; allowed keys: "):
        build_backend(cfg)


def test_unknown_type_lists_choices():
    with pytest.raises(ConfigError, match=r"unknown backend type 'kalman'; choices: batch, ekf, isam2, ukf"):
        build_backend({"type": "kalman"})


def test_missing_type_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="missing required key 'type' for the backend"):
        build_backend({})
    bad = tmp_path / "bad.yaml"
    bad.write_text("type: [ekf\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml:\d+: invalid YAML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "missing.yaml")


def test_parse_params_types_and_required():
    declared = {"a": Param(kind="float"), "b": Param(2, kind="int"), "c": Param("x", kind="str", choices=("x", "y"))}
    assert parse_params(declared, {"a": 1}, "t") == {"a": 1.0, "b": 2, "c": "x"}
    with pytest.raises(ConfigError, match="missing required key 'a' for t"):
        parse_params(declared, {}, "t")
    with pytest.raises(ConfigError, match=r"key 'b' of t must be an integer, got 2\.5"):
        parse_params(declared, {"a": 1, "b": 2.5}, "t")
    with pytest.raises(ConfigError, match="key 'c' of t must be one of 'x', 'y'; got 'z'"):
        parse_params(declared, {"a": 1, "c": "z"}, "t")
    with pytest.raises(ConfigError, match="key 'a' of t must be a number, got True"):
        parse_params(declared, {"a": True}, "t")


def test_duplicate_yaml_key_rejected():
    with pytest.raises(ConfigError, match="<string>:2: duplicate key 'a'"):
        parse_config_text("a: 1\na: 2\n")


def test_third_party_component_registers_without_core_edit():
    @register("backend", "constant_test")
    class Constant(Configurable):
        type_name = "constant_test"
        params = {"value": Param(1.0)}

        def __init__(self, value):
            self.value = value

    try:
        assert "constant_test" in names("backend")
        assert build("backend", {"type": "constant_test", "value": 4}).value == 4.0
    finally:
        unregister("backend", "constant_test")
    assert "constant_test" not in names("backend")


def test_builtin_components_come_from_the_entry_point_groups():
    from importlib import metadata

    for kind, group in (("backend", "mono_ssl.backends"), ("frontend", "mono_ssl.frontends")):
        declared = {ep.name for ep in metadata.entry_points(group=group)}
        assert declared >= ({"ekf", "ukf", "isam2", "batch"} if kind == "backend" else
                            {"oracle", "neural", "seldnet", "toa"})
        assert set(names(kind)) >= declared
    assert "\"backends." not in (Path(__file__).parents[1] / "mono_ssl" / "registry.py").read_text()


def test_a_foreign_package_that_takes_the_name_backends_is_explained(monkeypatch):
    import sys
    import types

    from mono_ssl.registry import check_builtin_package

    check_builtin_package("backends")  # ours: no error
    fake = types.ModuleType("backends")
    fake.__file__ = "/elsewhere/site-packages/backends/__init__.py"
    monkeypatch.setitem(sys.modules, "backends", fake)
    with pytest.raises(ConfigError) as info:
        check_builtin_package("backends")
    assert str(info.value) == ("the import name 'backends' belongs to another package "
                               "(/elsewhere/site-packages/backends/__init__.py), which hides mono-ssl's backends; "
                               "uninstall or rename that package, or put mono-ssl ahead of it on sys.path")


def test_a_components_defaults_come_from_its_params_table_alone():
    class Quiet(Configurable):
        params = {"level": Param(0.5, "float"), "name": Param(kind="str")}

        def __init__(self, *, level: float, name: str) -> None:
            self.level, self.name = level, name

    assert Quiet(name="q").level == 0.5  # the table's default, written nowhere else
    with pytest.raises(TypeError, match=r"Loud.__init__ gives 'level' the default 0.7, but Loud.params says 0.5"):
        class Loud(Configurable):
            params = {"level": Param(0.5, "float")}

            def __init__(self, level: float = 0.7) -> None:
                self.level = level
    with pytest.raises(TypeError, match=r"Mute.__init__ lacks the declared parameter 'level'"):
        class Mute(Configurable):
            params = {"level": Param(0.5, "float")}

            def __init__(self) -> None:
                pass

