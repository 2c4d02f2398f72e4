"""Room adaptation: ``mono_ssl.training.finetune`` and ``mono-ssl finetune``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch
from synthetic import synthetic_rir  # noqa: E402

from frontends.checkpoint import load_checkpoint
from mono_ssl.cli import main
from mono_ssl.datasets.real_rirs import FS, KnownDistanceRecording, load_recording_set, play
from mono_ssl.errors import UserError
from mono_ssl.evaluation import SigmaCalibration
from mono_ssl.registry import build_frontend
from mono_ssl.training.finetune import HEAD_PREFIXES, FinetuneSettings, finetune, load_start, write_finetuned

DISTANCES = (1.0, 2.5, 4.0)
FAST = FinetuneSettings(steps=30, lr=1e-3, batch_size=6, eval_every=10, eval_windows=4, sigma="heldout")


@pytest.fixture(scope="module")
def recordings() -> list[KnownDistanceRecording]:
    return [KnownDistanceRecording(f"p{i}.wav", d, play(synthetic_rir(d, i), 1.0, 30.0, i))
            for i, d in enumerate(DISTANCES)]


@pytest.fixture(scope="module")
def adapted(recordings):
    torch.set_num_threads(1)
    return finetune("shipped", recordings, FAST)


def _mse(model, recordings) -> float:
    """MSE (m²) of ``model`` on 10 windows of 0.2 s spread over each whole recording."""
    x, y = [], []
    for rec in recordings:
        for s in np.linspace(0, len(rec.audio) - 3200, 10).astype(int):
            x.append(rec.audio[s:s + 3200].astype(np.float32))
            y.append(rec.distance)
    with torch.inference_mode():
        pred = model.eval()(torch.from_numpy(np.stack(x))).reshape(len(x), -1).mean(dim=1).numpy()
    return float(np.mean((pred - np.array(y)) ** 2))


def test_fine_tuning_lowers_the_loss_on_the_adaptation_recordings(recordings, adapted):
    start, _ = load_start("shipped")
    from frontends.checkpoint import build_model

    before = _mse(build_model(start), recordings)
    after = _mse(adapted.model, recordings)
    assert after < 0.5 * before, (before, after)
    assert adapted.history[0]["step"] == 0 and adapted.history[-1]["step"] == FAST.steps
    assert adapted.adaptation["heldout_after"]["heldout_mse"] < adapted.adaptation["heldout_before"]["heldout_mse"]


def test_head_only_fine_tuning_leaves_the_other_layers_as_they_were(recordings):
    start, _ = load_start("shipped")
    result = finetune("shipped", recordings, FinetuneSettings(steps=3, lr=1e-3, batch_size=3, eval_every=1,
                                                              eval_windows=2, layers="head"))
    state = result.model.state_dict()
    changed = {k for k, v in start["state_dict"].items() if not torch.equal(v, state[k])}
    assert changed, "nothing was trained"
    assert all(k.startswith(HEAD_PREFIXES) for k in changed), sorted(changed)


def test_the_written_checkpoint_loads_and_records_the_adaptation(tmp_path, recordings, adapted):
    path = write_finetuned(adapted, tmp_path / "room.pt")
    ckpt = load_checkpoint(path)
    meta = ckpt["adaptation"]
    assert meta["start"] == "shipped" and meta["positions"] == 3
    assert [r["distance_m"] for r in meta["recordings"]] == list(DISTANCES)
    assert meta["settings"]["steps"] == FAST.steps and meta["best_step"] == adapted.adaptation["best_step"]
    assert meta["sigma_calibration_before"] == load_start("shipped")[0]["sigma_calibration"]
    assert ckpt["sigma_calibration"] == adapted.sigma_calibration != meta["sigma_calibration_before"]
    assert "optimizer" not in ckpt and "metrics" not in ckpt
    frontend = build_frontend({"type": "neural", "checkpoint": str(path)})
    cal = adapted.sigma_calibration
    est = frontend.estimate(recordings[1].audio[:3200], FS)
    assert est.sigma == pytest.approx(max(cal["min"], cal["intercept"] + cal["slope"] * est.range))
    torch.testing.assert_close(frontend.model.state_dict(), adapted.model.state_dict())


def test_the_cross_validated_sigma_is_wider_than_the_adapted_networks_own(recordings):
    quick = dataclasses.replace(FAST, steps=10, eval_every=5)
    own = finetune("shipped", recordings, quick)
    cv = finetune("shipped", recordings, dataclasses.replace(quick, sigma="cv"))
    torch.testing.assert_close(cv.model.state_dict(), own.model.state_dict())  # the same network, another sigma
    r = np.linspace(1.0, 4.0, 7)
    assert np.all(SigmaCalibration.from_dict(cv.sigma_calibration).sigma(r)
                  > SigmaCalibration.from_dict(own.sigma_calibration).sigma(r))


def test_the_start_sigma_keeps_the_start_networks_calibration_and_writes_it(recordings, tmp_path):
    quick = dataclasses.replace(FAST, steps=10, eval_every=5)
    own = finetune("shipped", recordings, quick)
    kept = finetune("shipped", recordings, dataclasses.replace(quick, sigma="start"))
    torch.testing.assert_close(kept.model.state_dict(), own.model.state_dict())  # the same network, another sigma
    start = load_start("shipped")[0]["sigma_calibration"]
    assert kept.sigma_calibration == start != own.sigma_calibration
    assert load_checkpoint(write_finetuned(kept, tmp_path / "kept.pt"))["sigma_calibration"] == start


def test_one_distance_or_a_too_short_recording_is_refused(recordings):
    same = [KnownDistanceRecording(r.file, 1.5, r.audio) for r in recordings[:2]]
    with pytest.raises(UserError) as exc:
        finetune("shipped", same, FAST)
    assert str(exc.value) == "fine-tuning needs recordings at 2 or more distinct distances; all 2 are at 1.5 m"
    short = [recordings[0], KnownDistanceRecording("s.wav", 3.0, recordings[1].audio[:6000])]
    with pytest.raises(UserError) as exc:
        finetune("shipped", short, FAST)
    assert str(exc.value) == ("recording s.wav is 0.375 s long; fine-tuning on 0.2 s windows needs at least 0.4 s "
                              "(a training part and a held-out part)")


def _write_recordings(folder: Path, rows: list[tuple[str, str]], recordings) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "metadata.csv").write_text("file,distance_m,note\n" + "".join(f"{f},{d},x\n" for f, d in rows))
    for rec in recordings:
        sf.write(folder / rec.file, rec.audio.astype(np.float32), FS, subtype="FLOAT")
    return folder


def test_a_recording_folder_is_read_at_16_khz(tmp_path, recordings):
    folder = _write_recordings(tmp_path / "rec", [(r.file, str(r.distance)) for r in recordings], recordings)
    read = load_recording_set(folder)
    assert [(r.file, r.distance) for r in read] == [(r.file, r.distance) for r in recordings]
    np.testing.assert_allclose(read[2].audio, recordings[2].audio, atol=1e-7)


def test_the_command_writes_an_adapted_checkpoint(tmp_path, capsys, recordings):
    folder = _write_recordings(tmp_path / "rec", [(r.file, str(r.distance)) for r in recordings], recordings)
    out = tmp_path / "room.pt"
    assert main(["finetune", "--recordings", str(folder), "--model", "shipped", "--out", str(out), "--steps", "2",
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("fine-tuned shipped on 3 recordings at 3 distances: held-out MAE ")
    assert text.endswith(f"wrote {out}\n")
    assert load_checkpoint(out)["adaptation"]["settings"]["steps"] == 2


@pytest.mark.parametrize(("rows", "extra", "message"), [
    (None, [], "recording folder {dir} not found"),
    ("no metadata", [], "{dir} has no metadata.csv (with columns file,distance_m)"),
    ([("p0.wav", "near")], [], "{dir}/metadata.csv line 2: distance_m must be a positive number of metres, "
                               "got 'near'"),
    ([("p0.wav", "1.0"), ("gone.wav", "2.0")], [], "{dir}/metadata.csv line 3: gone.wav not found in {dir}"),
    ([("p0.wav", "2.0"), ("p1.wav", "2.0")], [],
     "fine-tuning needs recordings at 2 or more distinct distances; all 2 are at 2 m"),
    ([("p0.wav", "1.0"), ("p1.wav", "2.0")], ["--checkpoint", "a.pt"], "give --checkpoint or --model, not both"),
    ([("p0.wav", "1.0"), ("p1.wav", "2.0")], ["--model", "hall"],
     "--model must be one of shipped, paper-room, distilled, distilled-wide, distilled-omni; got 'hall'"),
])
def test_bad_input_is_one_line_naming_the_problem(tmp_path, capsys, recordings, rows, extra, message):
    folder = tmp_path / "rec"
    if rows == "no metadata":
        folder.mkdir()
    elif rows is not None:
        _write_recordings(folder, rows, recordings[:2])
    args = ["finetune", "--recordings", str(folder), "--out", str(tmp_path / "o.pt"), "--quiet", *extra]
    if "--checkpoint" in extra:
        args += ["--model", "shipped"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err == f"mono-ssl finetune: error: {message.format(dir=folder)}\n"
    assert not (tmp_path / "o.pt").exists()


@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    """The tiny demo scene (half a lap at 0.4 m/s, 7.9 s) as a WAV and its poses, and its plan."""
    import soundfile as sf

    from mono_ssl import scene
    from mono_ssl.config import load_config
    from mono_ssl.io import write_poses_csv
    from mono_ssl.paths import configs_dir

    folder = tmp_path_factory.mktemp("moving")
    plan = scene.parse_demo(load_config(configs_dir() / "demo_tiny.yaml"), "demo_tiny")
    rec = scene.simulate_plan(plan)
    sf.write(str(folder / "lap.wav"), rec.audio, rec.fs, subtype="FLOAT")
    write_poses_csv(folder / "poses.csv", rec.trajectory.times - rec.trajectory.times[0], rec.trajectory.poses)
    return folder, plan, rec


def test_a_recording_along_a_path_gives_pieces_labelled_by_the_distance_at_their_centre(moving):
    from mono_ssl.datasets.real_rirs import recordings_along_a_path
    from mono_ssl.geometry import interpolate_poses

    _, plan, rec = moving
    times = rec.trajectory.times - rec.trajectory.times[0]
    source = plan["source"]["position"]
    pieces = recordings_along_a_path(rec.audio, rec.fs, times, rec.trajectory.poses, source, positions=4,
                                     seconds=1.0, name="lap.wav")
    centres = np.linspace(0.5, times[-1] - 0.5, 4)
    assert [p.file for p in pieces] == [f"lap.wav@{c:.1f}s" for c in centres]
    for p, c in zip(pieces, centres):
        x, y, _ = interpolate_poses(times, rec.trajectory.poses, c)
        assert p.distance == pytest.approx(np.hypot(x - source[0], y - source[1]), abs=1e-9)
        np.testing.assert_array_equal(p.audio, rec.audio[int(round(c * 16000)) - 8000:int(round(c * 16000)) + 8000])
    with pytest.raises(UserError, match=r"overlap by less than one 9 s piece"):
        recordings_along_a_path(rec.audio, rec.fs, times, rec.trajectory.poses, source, seconds=9.0)


def test_the_command_adapts_on_a_recording_along_a_path(tmp_path, capsys, moving):
    folder, plan, _ = moving
    out = tmp_path / "room.pt"
    x, y = plan["source"]["position"]
    assert main(["finetune", "--audio", str(folder / "lap.wav"), "--poses", str(folder / "poses.csv"), "--source",
                 str(x), str(y), "--positions", "3", "--seconds", "1.5", "--model", "shipped", "--out", str(out),
                 "--steps", "2", "--sigma", "heldout", "--quiet"]) == 0
    assert capsys.readouterr().out.startswith("fine-tuned shipped on 3 recordings at 3 distances: held-out MAE ")
    assert [r["file"] for r in load_checkpoint(out)["adaptation"]["recordings"]][0].startswith("lap.wav@")


@pytest.mark.parametrize(("args", "message"), [
    (["--recordings", "r", "--audio", "a.wav"], "give --recordings or --audio/--poses/--source, not both (--audio "
                                                "given)"),
    (["--audio", "a.wav", "--poses", "p.csv"], "give --recordings DIR, or --audio REC.wav --poses POSES.csv "
                                               "--source X Y"),
    (["--audio", "a.wav", "--poses", "p.csv", "--source", "1", "2", "--positions", "1"],
     "--positions must be >= 2 and --seconds > 0; got 1 and 3.0"),
])
def test_the_path_input_checks_its_arguments(tmp_path, capsys, args, message):
    assert main(["finetune", *args, "--out", str(tmp_path / "o.pt"), "--quiet"]) == 1
    assert capsys.readouterr().err == f"mono-ssl finetune: error: {message}\n"
