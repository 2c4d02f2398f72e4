"""The ``mono-ssl example`` command: exit codes and the table it prints."""

from __future__ import annotations

import re

import pytest

from mono_ssl.cli import main
from mono_ssl.cli.example import SOURCE, run_example, simulate_ranges

ROW = re.compile(r"^(\S+)\s+(-?\d+\.\d+)\s+(-?\d+\.\d+)\s+(\d+\.\d+)\s+(\d+\.\d+)\s+(\d+\.\d+)$")


def _rows(text: str) -> list[tuple[str, tuple[float, ...]]]:
    """(backend, (x, y, final error, mean error, us/update)) for each table row, in order."""
    return [(m.group(1), tuple(float(v) for v in m.groups()[1:]))
            for m in map(ROW.match, text.splitlines()) if m]


def test_example_prints_every_backend(capsys):
    assert main(["example", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "source at (2.0, 2.5) m" in out and "sigma 0.1 m, seed 1" in out
    rows = _rows(out)
    assert [name for name, _ in rows] == ["ekf", "ukf", "isam2", "batch"]
    for name, (x, y, final, mean, cost) in rows:
        assert abs(x - SOURCE[0]) < 0.2 and abs(y - SOURCE[1]) < 0.2, name
        assert final < 0.2, name  # 300 ranges with sigma 0.1 m around a full circle (measured 0.01-0.12 m)
        assert final <= mean, name  # the estimate improves over the run
        assert cost > 0.0
    smoothers = dict(rows)
    assert smoothers["isam2"][2] < 0.05  # measured 0.012 m (seed 1)
    # the same factor graph, online and offline: the same answer (to the printed 1 mm)
    assert smoothers["isam2"][:2] == pytest.approx(smoothers["batch"][:2], abs=2e-3)


def test_example_backend_option_and_seed(capsys):
    assert main(["example", "--backend", "ekf", "--backend", "ekf", "--seed", "3", "--sigma", "0.2"]) == 0
    rows = _rows(capsys.readouterr().out)
    assert [name for name, _ in rows] == ["ekf", "ekf"] and rows[0][1][:4] == rows[1][1][:4]
    a = run_example(["ekf"], seed=3, sigma=0.2)[0]
    b = run_example(["ekf"], seed=3, sigma=0.2)[0]
    c = run_example(["ekf"], seed=4, sigma=0.2)[0]
    assert a.position == b.position and a.position != c.position  # seeded


def test_noise_free_ranges_are_exact():
    ms = simulate_ranges(seed=0, sigma=1e-9, count=50)
    assert len(ms) == 50 and ms[0].robot_pose == pytest.approx((0.0, 0.0, 0.0))
    # the sensor 0.1 m ahead of the start pose is sqrt(1.9² + 2.5²) from the source
    assert ms[0].range == pytest.approx((1.9**2 + 2.5**2) ** 0.5, abs=1e-6)
    assert all(b.time > a.time for a, b in zip(ms, ms[1:]))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--backend", "nope"], "--backend 'nope' is neither a YAML file nor a backend type; types: batch, ekf"),
        (["--sigma", "0"], "--sigma must be a finite number > 0 m, got 0.0"),
        (["--sigma", "nan"], "--sigma must be a finite number > 0 m, got nan"),
        (["--measurements", "2"], "--measurements must be at least 3, got 2"),
    ],
)
def test_example_bad_options_exit_1(capsys, argv, message):
    assert main(["example", *argv]) == 1
    err = capsys.readouterr().err
    assert err.startswith("mono-ssl example: error: ") and message in err
    assert err.count("\n") == 1  # one line, no traceback


def test_example_backend_yaml(tmp_path, capsys):
    path = tmp_path / "wide.yaml"
    path.write_text("type: ekf\ninitial_covariance: [[4.0, 0.0], [0.0, 4.0]]\n")
    assert main(["example", "--backend", str(path)]) == 0
    assert [name for name, _ in _rows(capsys.readouterr().out)] == [str(path)]
    path.write_text("type: ekf\nbogus: 1\n")
    assert main(["example", "--backend", str(path)]) == 1
    assert "unknown key 'bogus'" in capsys.readouterr().err
