"""The Sim1-Sim4 data sets, moving-robot recordings and ``mono-ssl simulate``."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
import soundfile as sf
import torch

from mono_ssl.cli import main
from mono_ssl.config import parse_config_text
from mono_ssl.errors import ConfigError, MeasurementError
from mono_ssl.geometry import sensor_positions
from mono_ssl.sim import DatasetSpec, DistanceDataset, load_dataset_spec, simulate_recording
from mono_ssl.sim.recording import crossfade, global_to_room
from mono_ssl.trajectories import Trajectory, circle, lawnmower, random_waypoints, through_waypoints

ROOM = (5.9, 6.9, 2.9)
SOURCE = (4.0, 4.5, 1.2)  # room coordinates: (2.0, 2.5) in the default global frame at (2, 2, 0)


# --- data sets -------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("name", "counts"), [("sim1", (36000, 2250, 6750)), ("sim2", (40000, 2500, 7500)),
                                              ("sim3", (400000, 25000, 75000)), ("sim4", (425000, 25000, 50000))])
def test_table_i_sizes_and_split_fractions(name, counts):
    spec = load_dataset_spec(name)
    assert tuple(len(DistanceDataset(spec, split)) for split in ("train", "val", "test")) == counts
    assert sum(counts) == spec.n_samples


def test_sim1_split_is_by_microphone_position_and_disjoint():
    spec = load_dataset_spec("sim1")
    units = {s: {tuple(u) for u in spec.split_units(s)} for s in ("train", "val", "test")}
    assert not (units["train"] & units["val"]) and not (units["train"] & units["test"])
    assert not (units["val"] & units["test"])
    assert len(units["train"] | units["val"] | units["test"]) == 900
    positions = {s: {tuple(spec.mic_position(spec.room(0)[0], m)) for _, m in units[s]} for s in units}
    assert not (positions["train"] & positions["test"])


def test_sim4_is_sim3_resplit_by_room():
    sim3, sim4 = load_dataset_spec("sim3"), load_dataset_spec("sim4")
    for r in (0, 17, 99):
        np.testing.assert_array_equal(sim3.room(r)[0], sim4.room(r)[0])
    rooms = {s: set(sim4.split_units(s)[:, 0].tolist()) for s in ("train", "val", "test")}
    assert (len(rooms["train"]), len(rooms["val"]), len(rooms["test"])) == (85, 5, 10)
    assert not (rooms["train"] & rooms["test"]) and not (rooms["val"] & rooms["test"])
    # the same (room, mic, source) gives the same sample in both data sets
    a = DistanceDataset(sim3, "train", calibrate_t60=False)
    b = DistanceDataset(sim4, "train" if 0 in rooms["train"] else "val" if 0 in rooms["val"] else "test",
                        calibrate_t60=False)
    ga = a.geometry(0)
    gb = b.geometry(int(np.nonzero((b.units[:, 0] == ga["room"]) & (b.units[:, 1] == ga["mic"]))[0][0]) * 50)
    np.testing.assert_array_equal(ga["source_xyz"], gb["source_xyz"])


def test_sample_is_deterministic_and_labelled_with_horizontal_distance():
    a = DistanceDataset("sim2", "test")
    b = DistanceDataset(load_dataset_spec("sim2"), "test")
    for i in (0, 123, len(a) - 1):
        xa, da = a[i]
        xb, db = b[i]
        assert xa.dtype == torch.float32 and xa.shape == (3200,) and da.dtype == torch.float32 and da.ndim == 0
        torch.testing.assert_close(xa, xb, rtol=0, atol=0)
        assert float(da) == float(db)
        _, info = a.item(i)
        mic, src = np.array(info["mic_xyz"]), np.array(info["source_xyz"])
        assert float(da) == pytest.approx(np.hypot(*(mic[:2] - src[:2])), abs=1e-6)  # 2-D, not 3-D
        assert np.all(src > 0) and np.all(src < np.array(info["room_dim"]))
        assert 0.1 - 1e-9 <= float(da) <= 6.0 and 0.5 <= src[2] <= 2.0
        rms_db = 20 * np.log10(np.sqrt(np.mean(xa.numpy().astype(float) ** 2)))
        assert -25.0 - 1e-3 <= rms_db <= -20.0 + 1e-3


@pytest.mark.parametrize("calibrate", [False, True])
def test_sample_is_the_steady_state_chirp_through_the_rir(calibrate):
    from scipy.signal import fftconvolve

    from mono_ssl.sim import chirp_train

    ds = DistanceDataset("sim2", "train", calibrate_t60=calibrate)
    audio, info = ds.item(77)
    h = ds.rir(ds.geometry(info["sample"]))  # the RIR with its 80 Hz high-pass, in the time domain
    periods = len(h) // 1600 + 5
    y = fftconvolve(chirp_train(0.1 * periods), h)[: 1600 * periods]
    start = 1600 * (periods - 4) + info["offset"]  # after the RIR has filled: the steady state
    expected = y[start:start + len(audio)]
    expected *= np.sqrt(np.mean(audio.astype(float) ** 2) / np.mean(expected**2))
    np.testing.assert_allclose(audio, expected, atol=2e-3 * np.max(np.abs(audio)))


def test_labels_cover_the_distance_range_and_modes_mix():
    ds = DistanceDataset("sim1", "train", segment_seconds=0.05)
    infos = [ds.item(i)[1] for i in range(0, len(ds), len(ds) // 120)]
    d = np.array([info["distance"] for info in infos])
    assert d.min() < 0.6 and d.max() > 4.5
    modes = [info["calibrate_t60"] for info in infos]
    assert 0.3 < np.mean(modes) < 0.7  # "mix": both RIR modes, about half each
    assert ds[0][0].shape == (800,)
    faithful = DistanceDataset("sim1", "train", segment_seconds=0.05, calibrate_t60=False)
    assert not any(faithful.item(i)[1]["calibrate_t60"] for i in range(5))


def test_length_and_epoch_draw_new_random_segments():
    ds = DistanceDataset("sim1", "train", length=8)
    assert len(ds) == 8
    first = [ds.sample_id(i) for i in range(8)]
    again = [ds.sample_id(i) for i in range(8)]
    ds.set_epoch(1)
    second = [ds.sample_id(i) for i in range(8)]
    assert first == again and first != second
    with pytest.raises(IndexError, match="index 8 out of range"):
        ds[8]


def test_dataloader_workers_reproduce_single_process_samples():
    ds = DistanceDataset("sim1", "val", segment_seconds=0.05, length=6)
    ds.set_epoch(3)
    direct = torch.stack([ds[i][0] for i in range(6)])
    loader = torch.utils.data.DataLoader(ds, batch_size=3, num_workers=2, multiprocessing_context="fork")
    batched = torch.cat([x for x, _ in loader])
    torch.testing.assert_close(batched, direct, rtol=0, atol=0)
    assert len({tuple(x[:8].tolist()) for x in batched}) == 6  # no two workers repeat a sample


def test_response_cache_gives_the_same_segments_and_stops_growing_when_full():
    plain = DistanceDataset("sim1", "train", segment_seconds=0.05, calibrate_t60="mix")
    # Room for exactly 3 responses of 1,600 float64 samples.
    cached = DistanceDataset("sim1", "train", segment_seconds=0.05, calibrate_t60="mix",
                             cache_mb=3 * 1600 * 8 / 2**20)
    for epoch in (0, 1):  # epoch 1 re-crops samples whose responses were cached in epoch 0
        plain.set_epoch(epoch)
        cached.set_epoch(epoch)
        for i in range(5):
            a, info_a = plain.item(i)
            b, info_b = cached.item(i)
            np.testing.assert_array_equal(a, b)
            assert info_a == info_b
    assert sorted(cached._responses) == [(0, False), (1, False), (2, False)]
    assert plain._responses == {}
    with pytest.raises(ConfigError, match="cache_mb must be a number of MiB >= 0, got -1"):
        DistanceDataset("sim1", cache_mb=-1)


def test_the_omnidirectional_view_is_the_same_segment_from_an_omnidirectional_loudspeaker():
    # The directional data set with its directivity switched off draws every other quantity from its own
    # stream, so it gives exactly the omnidirectional view; a facing loudspeaker (gain > 1) changes the audio.
    spec = load_dataset_spec("directional")
    omni_spec = dataclasses.replace(spec, augment=dataclasses.replace(spec.augment, directivity=None,
                                                                      directivity_hz=None))
    paired = DistanceDataset(spec, "val", teacher_view="omnidirectional")
    viewed = DistanceDataset(spec, "val", view="omnidirectional")
    omni = DistanceDataset(omni_spec, "val")
    gains = []
    for i in range(4):
        audio, distance, heard = paired[i]
        plain, info = paired.item(i)
        np.testing.assert_array_equal(audio.numpy(), plain)
        np.testing.assert_array_equal(heard.numpy(), omni.item(i)[0])
        np.testing.assert_array_equal(heard.numpy(), viewed.item(i)[0])
        assert float(distance) == pytest.approx(info["distance"]) and audio.shape == heard.shape
        gains.append(info["direct_gain"])
        if info["direct_gain"] != 1.0:
            assert np.max(np.abs(audio.numpy() - heard.numpy())) > 0.05 * np.max(np.abs(heard.numpy()))
    assert any(g > 1.0 for g in gains)
    assert viewed.item(0)[1]["direct_gain"] == 1.0 and len(DistanceDataset(spec, "val")[0]) == 2


def test_views_need_a_directional_data_set():
    with pytest.raises(ConfigError, match=r"^teacher_view='omnidirectional' needs a data set whose loudspeakers are "
                                          r"directional \(augment: directivity\); 'sim1' has only omnidirectional "
                                          r"ones, so the view would be the same audio$"):
        DistanceDataset("sim1", teacher_view="omnidirectional")
    with pytest.raises(ConfigError, match=r"^view must be one of None, 'omnidirectional', got 'cardioid'$"):
        DistanceDataset("directional", view="cardioid")


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("rooms: 0", "key 'rooms' of data-set spec must be > 0, got 0"),
        ("rooms: 2\nmic_grids: [2, 2]", "unknown key 'mic_grids' for data-set spec"),
        ("split_by: wall", "key 'split_by' of data-set spec must be one of 'mic', 'room'; got 'wall'"),
        ("split_fractions: [0.5, 0.1, 0.1]", "key 'split_fractions' of data-set spec must be three non-negative"),
        ("rt60: [0.05, 0.1]", "rt60 (0.05, 0.1) is shorter than the largest room"),
        ("calibrate_t60: maybe", "key 'calibrate_t60' of data-set spec must be true, false or 'mix', got 'maybe'"),
        ("signal: {f1: 9000.0}", "f1 must be between 0 and fs/2 = 8000 Hz, got 9000.0"),
    ],
)
def test_bad_spec_names_key_and_value(yaml_text, message):
    base = {"name": "t", "seed": 1, "rooms": 1, "room_min": [5.9, 6.9, 2.9], "room_max": [5.9, 6.9, 2.9],
            "rt60": [0.6, 0.6], "mic_grid": [2, 2], "sources_per_mic": 2}
    override = parse_config_text(yaml_text, source="spec.yaml")
    config = parse_config_text("\n".join(f"{k}: {json.dumps(v)}" for k, v in {**base, **override}.items()),
                               source="spec.yaml")
    with pytest.raises(ConfigError) as info:
        DatasetSpec.from_mapping(config)
    assert message in str(info.value)


def test_dataset_argument_errors():
    with pytest.raises(ConfigError, match="split must be one of train, val, test; got 'dev'"):
        DistanceDataset("sim1", "dev")
    with pytest.raises(ConfigError, match="length must be a positive integer or None, got 0"):
        DistanceDataset("sim1", length=0)
    with pytest.raises(ConfigError, match="config 'sim9' not found"):
        load_dataset_spec("sim9")


# --- recordings ----------------------------------------------------------------------------------------

def test_recording_geometry_and_distance_function():
    traj = circle(laps=0.02)  # the paper's circle, first 2 %: 3.1 s
    rec = simulate_recording(ROOM, 0.6, SOURCE, traj, mic_offset=(0.1, 0.0), frame_origin=(2.0, 2.0, 0.0), seed=1)
    assert rec.audio.dtype == np.float32 and rec.fs == 16000
    assert len(rec.audio) == int(np.floor(traj.duration * 16000)) + 1
    assert rec.source == pytest.approx((2.0, 2.5)) and rec.trajectory is traj
    for t in (0.0, 1.05, traj.duration):
        mic = sensor_positions(traj.at(t), (0.1, 0.0))
        assert rec.distance(t) == pytest.approx(np.hypot(mic[0] - 2.0, mic[1] - 2.5), abs=1e-9)
    # rotated global frame: the source maps back to the same room point
    rec2 = simulate_recording(ROOM, 0.6, SOURCE, traj, frame_origin=(3.0, 3.0, np.pi / 2), seed=1)
    np.testing.assert_allclose(global_to_room((3.0, 3.0, np.pi / 2), np.array(rec2.source)), SOURCE[:2], atol=1e-12)
    assert rec2.distance(0.0) == pytest.approx(np.hypot(3.0 - 4.0, 3.0 - 4.5))


@pytest.mark.parametrize("calibrate", [False, True])
def test_recording_has_no_clicks_at_rir_updates(calibrate):
    traj = through_waypoints([[0.0, 0.0], [1.5, 0.0]], speed=0.5)  # fast: RIR updates every 1 cm = 20 ms
    rec = simulate_recording(ROOM, 0.6, SOURCE, traj, seed=2, calibrate_t60=calibrate, source_phase=0.0)
    assert rec.update_interval == pytest.approx(0.02)
    audio, responses = rec.audio.astype(float), rec.info["responses"]
    # no sample-to-sample jump beyond what the static steady-state signals themselves have
    static = np.max(np.abs(np.diff(np.concatenate([responses, responses[:, :1]], axis=1), axis=1)))
    assert np.max(np.abs(np.diff(audio))) <= 1.001 * static
    # consecutive RIRs are alike (same images, microphone moved 1 cm), so cross-fading cannot cancel them
    change = np.linalg.norm(np.diff(responses, axis=0), axis=1) / np.linalg.norm(responses[:-1], axis=1)
    assert np.max(change) < 0.5
    # the hard switch the cross-fade avoids differs from it most half-way between updates, where it jumps
    per = int(round(rec.fs * rec.update_interval))
    hard = crossfade(responses, len(audio), per, hard=True)
    err = np.abs(hard - audio)[: per * 50].reshape(50, per)
    assert np.mean(err[:, per // 2 - 20:per // 2 + 20]) > 3 * np.mean(err[:, :20])


def test_recording_noise_level_and_seed():
    traj = through_waypoints([[0.0, 0.0], [0.3, 0.0]], speed=0.3)
    clean = simulate_recording(ROOM, 0.6, SOURCE, traj, seed=5)
    noisy = simulate_recording(ROOM, 0.6, SOURCE, traj, seed=5, snr_db=10.0)
    again = simulate_recording(ROOM, 0.6, SOURCE, traj, seed=5, snr_db=10.0)
    np.testing.assert_array_equal(noisy.audio, again.audio)
    noise = noisy.audio.astype(float) - clean.audio
    snr = 10 * np.log10(np.mean(clean.audio.astype(float) ** 2) / np.mean(noise**2))
    assert snr == pytest.approx(10.0, abs=0.3)
    assert -25.0 <= clean.source_level_dbfs <= -20.0


def test_recording_trajectories_lawnmower_and_random_waypoints():
    for traj in (lawnmower(width=2.0, height=1.0, lanes=2, speed=0.5),
                 random_waypoints(n=3, bounds=(-1.0, 1.0, -1.0, 1.0), speed=0.5, seed=3)):
        rec = simulate_recording(ROOM, 0.5, SOURCE, traj, seed=0, update_interval=0.05, max_step=0.05)
        assert len(rec.audio) == int(np.floor(traj.duration * 16000)) + 1
        assert rec.info["n_updates"] >= traj.duration / 0.05
        assert np.all(np.isfinite(rec.audio)) and np.std(rec.audio) > 0


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"trajectory": through_waypoints([[0.0, 0.0], [5.0, 0.0]], speed=1.0)}, MeasurementError,
         "trajectory leaves the room: at t=3.9"),
        ({"trajectory": Trajectory([0.0], [[0.0, 0.0, 0.0]])}, MeasurementError,
         "trajectory must have at least 2 poses spanning > 0 s, got 1 pose(s)"),
        ({"trajectory": (np.array([0.0, 0.2, 0.1]), np.zeros((3, 3)))}, MeasurementError,
         "trajectory times must increase strictly"),
        ({"trajectory": (np.array([]), np.zeros((0, 3)))}, MeasurementError, "non-empty"),
        ({"source_xyz": (4.0, 7.5, 1.0)}, ConfigError, "source_xyz=(4.0, 7.5, 1.0) is outside room"),
        ({"update_interval": 0.2}, ConfigError, "update_interval must be in (0, 0.1] s, got 0.2"),
        ({"fs": 0}, ConfigError, "fs must be a positive integer sampling rate in Hz, got 0"),
        ({"rt60": 0.0}, ConfigError, "rt60 must be > 0 s, got 0.0"),
        ({"room_dim": (-1.0, 6.9, 2.9)}, ConfigError, "room_dim must be positive and finite, got (-1.0, 6.9, 2.9)"),
        ({"mic_height": 3.5}, ConfigError, "mic_height=3.5 m is outside room height 2.9 m"),
    ],
)
def test_recording_bad_input(kwargs, error, message):
    args = {"room_dim": ROOM, "rt60": 0.6, "source_xyz": SOURCE,
            "trajectory": through_waypoints([[0.0, 0.0], [0.2, 0.0]], speed=0.5)}
    args.update(kwargs)
    with pytest.raises(error) as info:
        simulate_recording(**args)
    assert message in str(info.value)


# --- CLI -----------------------------------------------------------------------------------------------

def test_cli_simulate_writes_wavs_labels_and_metadata(tmp_path, capsys):
    out = tmp_path / "sim1"
    assert main(["simulate", "--config", "configs/sim/sim1.yaml", "--out", str(out), "--limit", "3",
                 "--split", "test"]) == 0
    with open(out / "labels.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["file"] for r in rows] == ["test_000000.wav", "test_000001.wav", "test_000002.wav"]
    ds = DistanceDataset("sim1", "test")
    for i, row in enumerate(rows):
        audio, fs = sf.read(out / row["file"], dtype="float32")
        assert fs == 16000
        np.testing.assert_array_equal(audio, ds[i][0].numpy())
        assert float(row["distance_m"]) == pytest.approx(float(ds[i][1]), abs=1e-5)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["count"] == 3 and meta["split"] == "test" and meta["spec"]["name"] == "sim1"
    assert meta["spec"]["n_test"] == 6750
    assert "wrote 3 test samples of sim1" in capsys.readouterr().out


def test_cli_simulate_errors_are_one_line(tmp_path, capsys):
    assert main(["simulate", "--config", "nope", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("mono-ssl simulate: error: config 'nope' not found") and "\n" not in err
    assert main(["simulate", "--config", "sim1", "--out", str(tmp_path), "--limit", "0"]) == 1
    assert "--limit must be a positive number of samples, got 0" in capsys.readouterr().err
