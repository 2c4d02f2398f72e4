"""Locating the source from the chirp's arrival time alone (``mono_ssl.source_fix``) and ``mono-ssl finetune
--source toa``, which labels a recording with it."""

from __future__ import annotations

import numpy as np
import pytest
import soundfile as sf

from mono_ssl import scene
from mono_ssl.cli import main
from mono_ssl.config import load_config
from mono_ssl.errors import UserError
from mono_ssl.paths import find_config
from mono_ssl.source_fix import locate_source
from mono_ssl.trajectories import circle

SOURCE = (2.0, 2.5)  # Location A
SKEW_PPM = 40.0


@pytest.fixture(scope="module")
def arc():
    """100 s of the demo's circle (about 230 degrees) at Location A, 20 dB, the loudspeaker 40 ppm fast."""
    plan = scene.parse_demo(load_config(find_config("demo")), "configs/demo.yaml")
    source = {"position": SOURCE, "height": plan["source"]["height"]}
    audio = dict(plan["audio"], snr_db=20.0, source_clock_ppm=SKEW_PPM)
    trajectory = circle(1.0, 0.04, 10.0, 100.0 * 0.04 / (2 * np.pi), (0.0, 0.0, 0.0))
    rec = scene.simulate(plan["room"], plan["frame_origin"], source, plan["microphone"], audio, trajectory, 7)
    times = rec.trajectory.times - rec.trajectory.times[0]
    return rec.audio, rec.fs, times, rec.trajectory.poses


def test_a_curved_path_locates_the_source_to_a_centimetre_and_its_clock(arc):
    audio, fs, times, poses = arc
    fix = locate_source(audio, fs, times, poses)
    assert np.hypot(fix.position[0] - SOURCE[0], fix.position[1] - SOURCE[1]) < 0.01
    assert fix.radius_2sigma <= 0.05
    assert fix.radius_2sigma == pytest.approx(2 * np.sqrt(np.linalg.eigvalsh(fix.covariance)[-1]))
    assert fix.source_clock_ppm == pytest.approx(SKEW_PPM, abs=1.0)
    assert not fix.covariance.flags.writeable
    assert fix.measurements == pytest.approx(10 * 100, abs=3)


def test_too_short_an_arc_is_refused_rather_than_trusted(arc):
    audio, fs, times, poses = arc
    keep = times <= 12.0
    with pytest.raises(UserError, match=r"^the chirp's arrival time did not locate the source from \d+ "
                                        r"pseudo-ranges: .*; record a longer, curved path or give the source's "
                                        r"position as --source X Y$"):
        locate_source(audio[:12 * fs], fs, times[keep], poses[keep])


def test_a_fix_coarser_than_asked_is_refused(arc):
    audio, fs, times, poses = arc
    with pytest.raises(UserError, match=r"its 2-sigma radius is 0\.\d{3} m, over 1e-05 m"):
        locate_source(audio, fs, times, poses, max_radius=1e-5)


def test_silence_is_refused_in_one_line(arc):
    _, fs, times, poses = arc
    with pytest.raises(UserError, match=r"^the chirp's arrival time was measured in no segment of the recording"):
        locate_source(np.zeros(20 * fs), fs, times[times <= 20.0], poses[times <= 20.0])


def test_finetune_labels_a_recording_with_the_source_the_chirp_locates(arc, tmp_path, capsys):
    from mono_ssl.io import write_poses_csv

    audio, fs, times, poses = arc
    sf.write(str(tmp_path / "lap.wav"), audio, fs, subtype="FLOAT")
    write_poses_csv(tmp_path / "poses.csv", times, poses)
    out = tmp_path / "room.pt"
    assert main(["finetune", "--audio", str(tmp_path / "lap.wav"), "--poses", str(tmp_path / "poses.csv"),
                 "--source", "toa", "--positions", "3", "--seconds", "1.5", "--model", "shipped", "--out", str(out),
                 "--steps", "2", "--sigma", "heldout", "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("source located by the chirp's arrival time at (2.00")
    assert lines[1].startswith("fine-tuned shipped on 3 recordings at 3 distances: held-out MAE ")


@pytest.mark.parametrize("value", [["1"], ["1", "x"], ["1", "2", "3"], ["nan", "2"]])
def test_a_source_that_is_neither_two_numbers_nor_toa_is_refused(tmp_path, capsys, value):
    assert main(["finetune", "--audio", "a.wav", "--poses", "p.csv", "--source", *value,
                 "--out", str(tmp_path / "o.pt"), "--quiet"]) == 1
    assert capsys.readouterr().err == (f"mono-ssl finetune: error: --source takes X Y (two numbers, m) or toa; "
                                       f"got {' '.join(value)!r}\n")
