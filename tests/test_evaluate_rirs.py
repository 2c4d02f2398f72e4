"""``mono-ssl evaluate --rirs``: a measured-RIR set read with one-line errors, the chirp played through it, and
the by-room table of a front-end's errors beside the constant predictor's."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from synthetic import synthetic_rir  # noqa: E402

from mono_ssl import build_frontend
from mono_ssl.cli import main
from mono_ssl.datasets.real_rirs import FS, load_rir_set, play, source_period
from mono_ssl.errors import UserError
from mono_ssl.evaluation import grouped_errors

REAL_RIRS = Path(os.environ.get("MONO_SSL_RIRS_DIR", Path(__file__).resolve().parents[2] / "shared/data/real_rirs"))


def _write_set(folder: Path, rows: list[tuple[str, str, str]], wavs: dict[str, np.ndarray] | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "metadata.csv").write_text("file,distance_m,room,t30_s\n"
                                         + "".join(f"{f},{d},{r},0.3\n" for f, d, r in rows))
    for name, h in (wavs or {}).items():
        sf.write(folder / name, h.astype(np.float32), FS, subtype="FLOAT")
    return folder


@pytest.fixture
def small_set(tmp_path) -> Path:
    rows = [("a1.wav", "1.0", "office"), ("a2.wav", "2.0", "office"), ("b1.wav", "3.0", "hall")]
    return _write_set(tmp_path / "rirs", rows, {f: synthetic_rir(float(d), i) for i, (f, d, _) in enumerate(rows)})


def test_a_set_is_read_in_file_order_at_16_khz(small_set):
    h48 = synthetic_rir(1.5, 9, 12000)
    sf.write(small_set / "c.wav", h48.astype(np.float32), 48000, subtype="FLOAT")
    with (small_set / "metadata.csv").open("a") as fh:
        fh.write("c.wav,1.5,hall,0.3\n")
    rirs = load_rir_set(small_set)
    assert [(r.file, r.distance, r.room) for r in rirs] == [("a1.wav", 1.0, "office"), ("a2.wav", 2.0, "office"),
                                                            ("b1.wav", 3.0, "hall"), ("c.wav", 1.5, "hall")]
    assert len(rirs[3].rir) == 4000  # 12,000 samples at 48 kHz resampled to 16 kHz
    np.testing.assert_allclose(rirs[0].rir, synthetic_rir(1.0, 0), atol=1e-7)  # float32 on disk


@pytest.mark.parametrize(
    ("rows", "wavs", "message"),
    [
        (None, None, "RIR folder {dir} not found"),
        ("no metadata", None, "{dir} has no metadata.csv (with columns file,distance_m,room)"),
        ("file,distance\nx.wav,1\n", None,
         "{dir}/metadata.csv: missing column(s) distance_m, room (need file,distance_m,room)"),
        ("file,distance_m,room\n", None, "{dir}/metadata.csv lists no RIRs"),
        ([("a.wav", "far", "office")], {"a.wav"},
         "{dir}/metadata.csv line 2: distance_m must be a positive number of metres, got 'far'"),
        ([("a.wav", "1", "office"), ("b.wav", "-2", "office")], {"a.wav", "b.wav"},
         "{dir}/metadata.csv line 3: distance_m must be a positive number of metres, got '-2'"),
        ([("a.wav", "1", "")], {"a.wav"}, "{dir}/metadata.csv line 2: empty room"),
        ([("a.wav", "1", "office"), ("gone.wav", "2", "office")], {"a.wav"},
         "{dir}/metadata.csv line 3: gone.wav not found in {dir}"),
    ],
)
def test_bad_input_is_one_line_naming_the_problem(tmp_path, capsys, rows, wavs, message):
    folder = tmp_path / "rirs"
    if isinstance(rows, list):
        _write_set(folder, rows, {name: synthetic_rir(1.0, 0) for name in wavs})
    elif rows == "no metadata":
        folder.mkdir()
    elif rows is not None:
        folder.mkdir()
        (folder / "metadata.csv").write_text(rows)
    expected = message.format(dir=folder)
    with pytest.raises(UserError) as err:
        load_rir_set(folder)
    assert str(err.value) == expected
    assert main(["evaluate", "--rirs", str(folder)]) == 1
    assert capsys.readouterr().err == f"mono-ssl evaluate: error: {expected}\n"


def test_an_unreadable_wav_is_named(tmp_path):
    folder = _write_set(tmp_path / "rirs", [("a.wav", "1", "office")])
    (folder / "a.wav").write_text("not audio")
    with pytest.raises(UserError, match=r"^.*metadata.csv line 2: cannot read a.wav as audio \("):
        load_rir_set(folder)


def test_the_played_chirp_is_the_steady_state_of_the_linear_convolution():
    h = synthetic_rir(2.0, 1, 5000)  # longer than three periods: the folding matters
    one = source_period()
    clean = play(h, 0.6, None, seed=0)
    linear = np.convolve(np.tile(one, 20), h)[8 * 1600: 8 * 1600 + len(clean)]  # 5000 samples in: steady
    np.testing.assert_allclose(clean, 0.05 * linear / np.max(np.abs(linear[:1600])), atol=1e-12)
    noisy = play(h, 0.6, 10.0, seed=3)
    noise = noisy - clean
    assert 10 * np.log10(np.mean(clean**2) / np.mean(noise**2)) == pytest.approx(10.0, abs=0.3)
    assert np.array_equal(noisy, play(h, 0.6, 10.0, seed=3)) and not np.array_equal(noisy, play(h, 0.6, 10.0, 4))


def test_grouped_errors_by_room_beside_the_constant_predictor():
    pred = np.array([1.5, 1.0, 3.0, 2.0])
    truth = np.array([1.0, 2.0, 2.0, 4.0])
    sigma = np.array([0.6, 0.6, 0.4, 0.4])
    office, hall, total = grouped_errors(pred, truth, sigma, ["office", "office", "hall", "hall"])
    assert (office.name, office.n, office.mae, office.median) == ("office", 2, 0.75, 0.75)
    assert office.ratio == pytest.approx((1.5 + 0.5) / 2) and hall.ratio == pytest.approx((1.5 + 0.5) / 2)
    assert (office.coverage_1sigma, office.coverage_2sigma) == (0.5, 1.0)
    assert (hall.coverage_1sigma, hall.coverage_2sigma) == (0.0, 0.0)
    assert total.name == "all" and total.n == 4 and total.mae == pytest.approx(1.125)
    assert office.constant == hall.constant == 2.25  # the mean true distance of the whole set
    assert office.constant_mae == pytest.approx(0.75) and hall.constant_mae == pytest.approx(1.0)
    assert total.constant_mae == pytest.approx(0.875)


def test_evaluate_rirs_prints_the_table_and_saves_it(small_set, tmp_path, capsys):
    out = tmp_path / "eval"
    rc = main(["evaluate", "--rirs", str(small_set), "--segments", "3", "--seconds", "0.5", "--quiet",
               "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    saved = json.loads((out / "metrics.json").read_text())
    rooms = {r["name"]: r for r in saved["rooms"]}
    assert list(rooms) == ["office", "hall", "all"]
    assert rooms["office"]["n"] == 6 and rooms["hall"]["n"] == 3 and saved["skipped"] == 0
    assert rooms["all"]["constant"] == pytest.approx(2.0)
    assert rooms["hall"]["constant_mae"] == pytest.approx(1.0)
    assert f"| hall | 3 | {rooms['hall']['mae']:.3f} |" in printed
    assert "constant 2.00 m: MAE (m)" in printed


def test_evaluate_refuses_both_or_neither_data_source(small_set, capsys):
    assert main(["evaluate", "--rirs", str(small_set), "--dataset", "sim1"]) == 1
    assert main(["evaluate"]) == 1
    message = ("mono-ssl evaluate: error: give --dataset (a simulated split) or --rirs DIR (measured RIRs), "
               "one of them\n")
    assert capsys.readouterr().err == 2 * message
    assert main(["evaluate", "--rirs", str(small_set), "--model", "hall-9"]) == 1
    assert capsys.readouterr().err == ("mono-ssl evaluate: error: --model must be one of shipped, paper-room, "
                                       "distilled, distilled-wide, distilled-omni; got 'hall-9'\n")


@pytest.mark.data
@pytest.mark.skipif(not (REAL_RIRS / "metadata.csv").is_file(), reason=f"no measured RIRs in {REAL_RIRS}")
def test_the_shared_measured_rirs_are_three_rooms_and_play():
    rirs = load_rir_set(REAL_RIRS)
    assert len(rirs) == 12
    assert {r.room: 0 for r in rirs}.keys() == {"booth", "meeting", "aula_carolina"}
    assert all(0.5 <= r.distance <= 5.0 for r in rirs)
    audio = play(rirs[0].rir, 0.2, 30.0, seed=0)
    assert audio.shape == (3200,) and np.max(np.abs(audio)) < 0.06


@pytest.mark.data
@pytest.mark.skipif(not (REAL_RIRS / "metadata.csv").is_file(), reason=f"no measured RIRs in {REAL_RIRS}")
def test_the_distilled_models_of_the_robots_rooms_read_the_measured_rooms_within_half_a_metre_with_an_honest_sigma():
    # `mono-ssl evaluate --rirs` with its defaults (20 segments per RIR, 30 dB, seed 0): distilled-omni 0.388 m and
    # distilled-wide 0.479 m, every error within 2 sigma; the distilled model, which heard only Sim4's rooms,
    # 0.539 m. Reading a facing loudspeaker as its teachers read an omnidirectional one takes the meeting room
    # (direct sound 4.3 dB stronger than its omnidirectional twin's) from 0.75 to 0.80 x its distance.
    from frontends.models import model_path
    from mono_ssl.datasets.real_rirs import predict_rirs

    rirs = load_rir_set(REAL_RIRS)
    totals, rooms = {}, {}
    for name in ("distilled", "distilled-wide", "distilled-omni"):
        result = predict_rirs(build_frontend({"type": "neural", "model": name}), rirs, seed=0, one_period=None,
                              progress=False)
        *by_room, total = grouped_errors(result.pred, result.truth, result.sigma, result.room)
        assert total.name == "all" and total.n == 240
        totals[name], rooms[name] = total, {g.name: g for g in by_room}
    assert model_path("distilled-omni").name == "distilled_omni.pt"
    assert totals["distilled-omni"].mae <= 0.42 < totals["distilled-wide"].mae <= 0.5 < totals["distilled"].mae
    assert rooms["distilled-omni"]["meeting"].mae < rooms["distilled-wide"]["meeting"].mae - 0.1
    for name in ("distilled-wide", "distilled-omni"):
        assert totals[name].coverage_2sigma >= 0.8 and totals[name].mae < totals[name].constant_mae


def test_direct_sound_spans_1_ms_before_to_2_ms_after_the_onset():
    from mono_ssl.datasets.real_rirs import direct_sound

    rir = np.zeros(4000)
    rir[100] = 0.05  # pre-ringing 26 dB below the peak: not the onset
    rir[300] = 0.2  # the onset: within 20 dB of the peak
    rir[302] = 1.0
    rir[900:] = 0.3 * np.exp(-np.arange(3100) / 800.0)  # the reverberation
    window = direct_sound(rir, 16000)
    assert (window.start, window.stop) == (300 - 16, 300 + 32)
    assert direct_sound(rir[290:], 16000) == slice(0, 10 + 32)  # no samples before the start
