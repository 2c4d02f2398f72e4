"""The ``ensemble`` front-end: its members' estimates reported as the mixture's mean and standard deviation,
``None`` when a member finds no signal, and one-line errors for configs it cannot combine."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from frontends.ensemble import EnsembleFrontend, mixture
from mono_ssl import build_frontend
from mono_ssl.cli import main
from mono_ssl.errors import ConfigError, MeasurementError
from mono_ssl.types import SegmentContext

SOURCE = (2.0, 1.0)
CONTEXT = SegmentContext(time=0.0, sensor_position=(0.0, 1.0))  # 2 m from SOURCE
AUDIO = np.full(3200, 0.1)


def _oracle(bias: float, sigma: float) -> dict:
    return {"type": "oracle", "source": list(SOURCE), "noise_std": 0.0, "bias": bias, "sigma": sigma}


def test_mixture_is_the_members_mean_and_variance_plus_disagreement():
    mean, sigma = mixture([2.0, 3.0], [0.1, 0.2], [0.5, 0.5])
    assert mean == pytest.approx(2.5)
    assert sigma == pytest.approx(math.sqrt(0.5 * 0.01 + 0.5 * 0.04 + 0.25))
    assert mixture([2.0, 2.0], [0.3, 0.3], [0.25, 0.75]) == pytest.approx((2.0, 0.3))


@pytest.mark.parametrize(("weights", "mean", "variance"), [
    (None, 2.5, 0.5 * 0.01 + 0.5 * 0.04 + 0.25),
    ([3, 1], 2.25, 0.75 * 0.01 + 0.25 * 0.04 + 0.75 * 0.25 ** 2 + 0.25 * 0.75 ** 2),
])
def test_the_ensemble_of_two_oracles_reports_their_mixture(weights, mean, variance):
    fe = build_frontend({"type": "ensemble", "members": [_oracle(0.0, 0.1), _oracle(1.0, 0.2)], "weights": weights})
    est = fe.estimate(AUDIO, 16000, CONTEXT)
    assert est.range == pytest.approx(mean)
    assert est.sigma == pytest.approx(math.sqrt(variance))
    assert est.kind == "range"
    batch = fe.estimate_batch([AUDIO, np.zeros(3200), AUDIO], 16000, [CONTEXT] * 3)
    assert batch[1] is None  # a member found no signal
    assert batch[0] == batch[2] == est


def test_no_signal_gives_none_and_bad_samples_raise():
    fe = build_frontend({"type": "ensemble", "members": [_oracle(0.0, 0.1), _oracle(1.0, 0.2)]})
    assert fe.estimate(np.zeros(3200), 16000, CONTEXT) is None
    bad = AUDIO.copy()
    bad[10] = np.nan
    with pytest.raises(MeasurementError, match="^audio segment has non-finite samples$"):
        fe.estimate(bad, 16000, CONTEXT)


@pytest.mark.parametrize(("config", "message"), [
    ({"members": [_oracle(0.0, 0.1)]}, "key 'members' of type 'ensemble' must be a list of at least two front-end "
                                       "configs, got [{'type': 'oracle',"),
    ({"members": "neural"}, "key 'members' of type 'ensemble' must be a list of at least two front-end configs, "
                            "got 'neural'"),
    ({"members": [_oracle(0.0, 0.1), "neural"]}, "member 1 of type 'ensemble' must be a front-end config (a mapping "
                                                 "with a 'type'), got 'neural'"),
    ({"members": [_oracle(0.0, 0.1), {"type": "toa"}]}, "member 1 of type 'ensemble' is of type 'toa'; an ensemble "
                                                        "combines front-ends that return ranges (e.g. 'neural')"),
    ({"members": [_oracle(0.0, 0.1), _oracle(1.0, 0.2)], "weights": [1.0]},
     "key 'weights' of type 'ensemble' must be 2 positive numbers, one per member, got [1.0]"),
    ({"members": [_oracle(0.0, 0.1), _oracle(1.0, 0.2)], "weights": [1.0, -1.0]},
     "key 'weights' of type 'ensemble' must be 2 positive numbers, one per member, got [1.0, -1.0]"),
    ({"members": [_oracle(0.0, 0.1), _oracle(1.0, 0.2)], "weights": "equal"},
     "key 'weights' of type 'ensemble' must be 2 positive numbers, one per member, got 'equal'"),
])
def test_configs_it_cannot_combine_are_refused(config, message):
    with pytest.raises(ConfigError) as err:
        build_frontend({"type": "ensemble", **config})
    assert str(err.value).startswith("<config>: " + message)


def test_a_member_with_a_bad_key_is_named():
    with pytest.raises(ConfigError, match="'runnr'"):
        build_frontend({"type": "ensemble", "members": [_oracle(0.0, 0.1), {"type": "neural", "runnr": "x"}]})


def test_the_default_ensemble_mixes_the_shipped_and_paper_room_models():
    from mono_ssl.sim.signals import chirp_train

    fe = EnsembleFrontend()
    assert [m.model_name for m in fe.members] == ["shipped", "paper-room"]
    assert fe.sigma_calibrated
    rng = np.random.default_rng(0)
    audio = 0.1 * chirp_train(0.2) + 0.003 * rng.standard_normal(3200)
    members = [m.estimate(audio, 16000) for m in fe.members]
    est = fe.estimate(audio, 16000)
    assert est.range == pytest.approx(0.5 * (members[0].range + members[1].range))
    spread = 0.5 * abs(members[0].range - members[1].range)
    assert est.sigma == pytest.approx(math.sqrt(0.5 * (members[0].sigma ** 2 + members[1].sigma ** 2) + spread ** 2))
    assert fe.describe()["weights"] == [0.5, 0.5]
    assert fe.describe()["small_batch_runner"] == "OnnxRunner+OnnxRunner"


def test_evaluate_takes_a_frontend_config(tmp_path, capsys):
    from synthetic import synthetic_rir
    from test_evaluate_rirs import _write_set

    rows = [("a.wav", "1.0", "office"), ("b.wav", "2.5", "office")]
    folder = _write_set(tmp_path / "rirs", rows, {f: synthetic_rir(float(d), i) for i, (f, d, _) in enumerate(rows)})
    out = tmp_path / "eval"
    rc = main(["evaluate", "--frontend", "{type: ensemble}", "--rirs", str(folder), "--segments", "2",
               "--seconds", "0.5", "--quiet", "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert printed.startswith("the ensemble front-end on 2 measured RIRs")
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["frontend"] == {"type": "ensemble"}
    assert {r["name"]: r["n"] for r in saved["rooms"]} == {"office": 4, "all": 4}
    assert main(["evaluate", "--frontend", "{type: toa}", "--rirs", str(folder)]) == 1
    assert main(["evaluate", "--frontend", "{type: ensemble}", "--model", "shipped", "--rirs", str(folder)]) == 1
    assert capsys.readouterr().err == (
        "mono-ssl evaluate: error: --frontend: the 'toa' front-end gives pseudo-ranges (distance plus an unknown "
        "clock offset), which evaluate cannot score against distances\n"
        "mono-ssl evaluate: error: give --frontend or --checkpoint/--model, not both\n")
