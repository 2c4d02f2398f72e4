"""The options that widen a data set beyond Sim1-Sim4 (rooms, heights, RIR-mode mix, sweep phase, directivity,
device responses, noise: ``mono_ssl.sim.augment``) and the wide data set built from them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mono_ssl.config import parse_config_text
from mono_ssl.errors import ConfigError
from mono_ssl.sim import DatasetSpec, DistanceDataset, chirp, load_dataset_spec, periodic_response, validate
from mono_ssl.sim import augment as aug
from mono_ssl.sim.datasets import RT60_FLOOR

BASE = {"name": "t", "seed": 7, "rooms": 4, "room_min": [5.9, 6.9, 2.9], "room_max": [5.9, 6.9, 2.9],
        "rt60": [0.6, 0.6], "mic_grid": [2, 2], "sources_per_mic": 3, "calibrate_t60": False}


def spec(**override):
    text = "\n".join(f"{k}: {json.dumps(v)}" for k, v in {**BASE, **override}.items())
    return DatasetSpec.from_mapping(parse_config_text(text, source="spec.yaml"))


def _samples(ds, n=6):
    return [ds.item(i) for i in range(n)]


# --- rooms, heights, RIR modes --------------------------------------------------------------------------


def test_log_room_draw_spans_offices_to_halls_and_rt60_clip_keeps_t60_feasible():
    s = spec(rooms=400, room_min=[2.5, 3.0, 2.4], room_max=[30.0, 40.0, 12.0], room_draw="log", rt60=[0.2, 1.5],
             rt60_clip=True)
    rooms = [s.room(r) for r in range(400)]
    dims = np.array([d for d, _ in rooms])
    t60 = np.array([t for _, t in rooms])
    assert np.all(dims >= np.array(s.room_min) - 1e-9) and np.all(dims <= np.array(s.room_max) + 1e-9)
    # log-uniform: the median volume sits near the geometric middle (uniform draws would put it ~7x higher)
    middle = math.sqrt(np.prod(s.room_min) * np.prod(s.room_max))
    assert 0.5 < np.median(np.prod(dims, axis=1)) / middle < 2.0
    floors = np.array([RT60_FLOOR * validate.min_rt60(d) for d in dims])
    assert np.all(t60 >= np.maximum(0.2, floors) - 1e-12) and np.all(t60 <= 1.5)
    assert t60.min() < 0.3 and floors.max() > 0.3  # both bounds act somewhere


def test_rt60_clip_needs_only_the_upper_t60_to_fit_the_largest_room():
    with pytest.raises(ConfigError, match=r"rt60 \(0.2, 0.4\) is shorter than the largest room"):
        spec(room_max=[30.0, 40.0, 12.0], rt60=[0.2, 0.4], rt60_clip=True)
    with pytest.raises(ConfigError, match=r"rt60 \(0.2, 1.5\) is shorter than the largest room"):
        spec(room_max=[30.0, 40.0, 12.0], rt60=[0.2, 1.5])  # without the clip the lower end must fit


def test_mic_height_range_is_drawn_per_position_and_kept_by_its_sources():
    s = spec(mic_height=[0.2, 1.6], sources_per_mic=4)
    ds = DistanceDataset(s, "train")
    infos = [ds.geometry(i) for i in range(len(ds))]
    heights = {(i["room"], i["mic"]): set() for i in infos}
    for i in infos:
        heights[(i["room"], i["mic"])].add(float(i["mic_xyz"][2]))
    assert all(len(h) == 1 for h in heights.values())  # one height per microphone position
    values = [h.pop() for h in heights.values()]
    assert len(set(values)) == len(values) and all(0.2 <= v <= 1.6 for v in values)
    with pytest.raises(ConfigError, match=r"microphones \(margin 0.5 m, height \(0.5, 3.0\) m\) do not fit"):
        spec(mic_height=[0.5, 3.0])
    with pytest.raises(ConfigError, match="key 'mic_height' of data-set spec must be > 0, or \\[low, high\\]"):
        spec(mic_height=[1.0, 0.5])


@pytest.mark.parametrize(("fraction", "expected"), [(0.0, 0.0), (1.0, 1.0)])
def test_calibrated_fraction_sets_the_mix_of_rir_modes(fraction, expected):
    ds = DistanceDataset(spec(calibrate_t60="mix", calibrated_fraction=fraction), "train")
    assert np.mean([ds.geometry(i)["calibrate_t60"] for i in range(len(ds))]) == expected
    half = DistanceDataset(spec(rooms=40, calibrate_t60="mix"), "train")
    assert 0.35 < np.mean([half.geometry(i)["calibrate_t60"] for i in range(len(half))]) < 0.65



def test_rooms_above_calibrated_above_take_the_calibrated_mode_and_the_rest_keep_their_draws():
    base = {"rooms": 40, "rt60": [0.3, 1.5], "calibrate_t60": "mix", "calibrated_fraction": 0.2}
    mixed = DistanceDataset(spec(**base), "train")
    split = DistanceDataset(spec(**base, calibrated_above=0.9), "train")
    a = [mixed.geometry(i) for i in range(len(mixed))]
    b = [split.geometry(i) for i in range(len(split))]
    long = np.array([g["rt60"] > 0.9 for g in b])
    assert 0.2 < long.mean() < 0.8
    assert all(g["calibrate_t60"] for g, is_long in zip(b, long) if is_long)
    assert [g["calibrate_t60"] for g, is_long in zip(b, long) if not is_long] == \
        [g["calibrate_t60"] for g, is_long in zip(a, long) if not is_long]
    assert np.mean([g["calibrate_t60"] for g, is_long in zip(a, long) if is_long]) < 0.5  # unlike the mix alone
    with pytest.raises(ConfigError, match="key 'calibrated_above' of data-set spec must be > 0"):
        spec(**base, calibrated_above=0.0)

# --- the source: sweep phase and directivity -------------------------------------------------------------


def test_chirp_phase_gives_the_cosine_sweep():
    t = np.arange(1600) / 16000
    np.testing.assert_allclose(chirp(phase=math.pi / 2), np.cos(np.pi * 8000 / 0.1 * t**2), atol=1e-12)
    sine, cosine = chirp(), chirp(phase=math.pi / 2)
    np.testing.assert_allclose(aug.phased_period(sine, cosine, 1.0), chirp(phase=1.0), atol=1e-12)


def test_sweep_phase_is_the_source_played_and_random_per_sample():
    fixed = DistanceDataset(spec(augment={"sweep_phase": math.pi / 2}), "train")
    # a geometry's image draws are used up by one render: a fresh one for each
    expected = periodic_response(fixed.rir(fixed.geometry(3)), chirp(phase=math.pi / 2))  # time-domain high-pass
    np.testing.assert_allclose(fixed.response(fixed.geometry(3)), expected, atol=2e-3 * np.max(np.abs(expected)))
    plain = DistanceDataset(spec(), "train")
    assert not np.allclose(plain.response(plain.geometry(3)), expected, atol=0.1 * np.max(np.abs(expected)))
    random = DistanceDataset(spec(augment={"sweep_phase": "random"}), "train")
    phases = [random.geometry(i)["sweep_phase"] for i in range(len(random))]
    assert len(set(phases)) == len(phases) and all(0 <= p < 2 * math.pi for p in phases)
    random.set_epoch(5)
    assert [random.geometry(i)["sweep_phase"] for i in range(len(random))] == phases  # a sample keeps its phase


def test_direct_gain_of_a_first_order_pattern():
    rng = np.random.default_rng(0)
    source, mic = np.array([1.0, 1.0, 1.5]), np.array([3.0, 1.0, 1.5])  # the microphone lies along +x
    assert aug.direct_gain(rng, (1.0, 1.0), source, mic) == 1.0  # omnidirectional
    gains = np.array([aug.direct_gain(rng, (0.5, 0.5), source, mic) for _ in range(4000)])
    # cardioid: sqrt(3) on axis, 0 behind; over random horizontal axes E[g^2] = (a^2 + (1-a)^2/2) / (a^2 + (1-a)^2/3)
    assert gains.max() == pytest.approx(math.sqrt(3), abs=1e-3) and gains.min() == pytest.approx(0, abs=1e-3)
    assert np.mean(gains**2) == pytest.approx(0.375 / (1 / 3), rel=0.03)


def test_an_aimed_loudspeaker_faces_the_microphone():
    rng = np.random.default_rng(2)
    source, mic = np.array([1.0, 1.0, 1.2]), np.array([3.0, 2.0, 1.2])
    aimed = np.array([aug.direct_gain(rng, (0.25, 0.25), source, mic, 1.0) for _ in range(500)])
    on_axis = (0.25 + 0.75 * math.cos(math.radians(aug.AIM_JITTER_DEG))) / 0.5  # a hypercardioid's rms is 0.5
    assert aimed.min() >= on_axis - 1e-9 and aimed.max() <= 2.0 + 1e-9  # +5.6 to +6 dB
    mixed = np.array([aug.direct_gain(rng, (0.25, 0.25), source, mic, 0.5) for _ in range(4000)])
    near = 0.5 + 0.5 * (2 * aug.AIM_JITTER_DEG / 360)  # half aimed, and a random axis lands as close 11 % of the time
    assert np.mean(mixed >= on_axis - 1e-9) == pytest.approx(near, abs=0.03)
    random_axis = np.array([aug.direct_gain(rng, (0.25, 0.25), source, mic) for _ in range(4000)])
    assert np.mean(random_axis) == pytest.approx(0.5, abs=0.03)  # the mean of cos psi is 0: a / rms


def test_directivity_scales_only_the_direct_path():
    ds = DistanceDataset(spec(augment={"directivity": [0.6, 1.0]}), "train")
    info = ds.geometry(2)
    assert info["direct_gain"] != 1.0
    omni = ds.rir(dict(info, direct_gain=1.0, _rng=ds.geometry(2)["_rng"]), highpass=False)
    directed = ds.rir(info, highpass=False)
    delay = int(round(np.linalg.norm(info["source_xyz"] - info["mic_xyz"]) / 343.0 * 16000))
    diff = directed - omni
    near = np.zeros(len(diff), dtype=bool)
    near[max(delay - 9, 0):delay + 10] = True
    assert np.abs(diff[~near]).max() == 0.0
    # the band-limited impulse's taps sum to about 1: the extra direct path is (gain - 1) / d
    d = np.linalg.norm(info["source_xyz"] - info["mic_xyz"])
    assert diff[near].sum() == pytest.approx((info["direct_gain"] - 1.0) / d, rel=0.02)
    with pytest.raises(ConfigError, match="augment directivity needs method 'fram', not 'ism'"):
        spec(method="ism", augment={"directivity": [0.5, 1.0]})


# --- the device response ----------------------------------------------------------------------------------


def test_a_crossover_makes_the_loudspeaker_omnidirectional_below_it_and_leaves_other_draws_alone():
    base = {"directivity": [0.25, 0.25], "aim_probability": 1.0}
    broadband = DistanceDataset(spec(augment=base), "train")
    crossed = DistanceDataset(spec(augment={**base, "directivity_hz": [1000.0, 1000.0]}), "train")
    omni = DistanceDataset(spec(), "train")
    info = crossed.geometry(1)
    assert info["directivity_hz"] == pytest.approx(1000.0) and info["direct_gain"] > 1.9  # aimed: about +6 dB
    assert broadband.geometry(1)["direct_gain"] == info["direct_gain"]  # the crossover draws from its own stream
    spectra = {}
    for name, ds in (("broadband", broadband), ("crossed", crossed), ("omni", omni)):
        spectra[name] = np.fft.rfft(ds.response(ds.geometry(1)))
    f = np.fft.rfftfreq(1600, 1 / 16000)
    w = aug.directivity_weight(16000, 1600, 1000.0)
    assert w[f == 1000.0] == pytest.approx(0.5) and w[0] == 0.0 and w[-1] > 0.98
    # the response is linear in the direct path: crossed = omni + w (broadband - omni) at every bin
    expect = spectra["omni"] + w * (spectra["broadband"] - spectra["omni"])
    np.testing.assert_allclose(spectra["crossed"], expect, atol=1e-9 * np.abs(spectra["omni"]).max())
    low, high = f < 200, f > 5000
    assert np.abs(spectra["crossed"][low] - spectra["omni"][low]).max() < 0.05 * np.abs(
        spectra["broadband"][low] - spectra["omni"][low]).max()
    assert np.abs(spectra["crossed"][high] - spectra["broadband"][high]).max() < 0.05 * np.abs(
        spectra["broadband"][high] - spectra["omni"][high]).max()
    with pytest.raises(ConfigError, match="directivity_hz needs directivity"):
        spec(augment={"directivity_hz": [500.0, 2000.0]})


def test_minimum_phase_keeps_the_magnitude_and_is_causal():
    n = 1600
    f = np.arange(n // 2 + 1) * 10.0
    log_mag = 0.6 * np.exp(-0.5 * (np.log2(np.maximum(f, 1) / 1000) / 0.5) ** 2)  # a smooth +5 dB bump
    h = aug.minimum_phase(log_mag, n)
    np.testing.assert_allclose(np.log(np.abs(h)), log_mag, atol=1e-6)
    impulse = np.fft.irfft(h, n=n)
    assert np.sum(impulse[n // 2:] ** 2) < 1e-6 * np.sum(impulse**2)  # no energy at negative times


def test_device_response_band_edges_and_eq_bound():
    rng = np.random.default_rng(3)
    flat = aug.device_response(rng, 16000, 1600, 0.0, (200.0, 200.0), None)  # no EQ, a 200 Hz high-pass
    assert abs(flat[20]) == pytest.approx(1 / math.sqrt(2), rel=1e-6)  # bin 20 = 200 Hz: -3 dB
    assert abs(flat[600]) == pytest.approx(1.0, abs=1e-3) and abs(flat[2]) < 0.02
    edges = aug.device_response(rng, 16000, 1600, 0.0, None, (4000.0, 4000.0))
    assert abs(edges[400]) == pytest.approx(1 / math.sqrt(2), rel=1e-6) and abs(edges[800]) < 1e-6
    eq = np.array([20 * np.log10(np.abs(aug.device_response(rng, 16000, 1600, 6.0, None, None)))
                   for _ in range(50)])
    assert np.abs(eq).max() <= 4 * 6.0 + 1e-6 and np.abs(eq).max() > 3.0  # 4 bumps of at most 6 dB, not flat
    assert aug.device_response(rng, 16000, 1600, 0.0, None, (8000.0, 8000.0)) == pytest.approx(1.0)  # at fs/2


def test_device_response_probability_and_its_effect_on_the_sample():
    on = DistanceDataset(spec(augment={"response_probability": 1.0, "lowpass_hz": [2000.0, 2000.0]}), "train")
    off = DistanceDataset(spec(), "train")
    a, info = on.item(0)
    b, _ = off.item(0)
    assert info["device_response"] is True
    band = np.fft.rfftfreq(len(a), 1 / 16000) > 6000
    energy = [np.sum(np.abs(np.fft.rfft(x))[band] ** 2) / np.sum(np.abs(np.fft.rfft(x)) ** 2) for x in (a, b)]
    assert energy[0] < 0.01 * energy[1]  # the 2 kHz low-pass took out the top of the sweep
    some = DistanceDataset(spec(rooms=20, augment={"response_probability": 0.5}), "train")
    share = np.mean([some.geometry(i)["device_response"] for i in range(len(some))])
    assert 0.3 < share < 0.7


# --- noise -------------------------------------------------------------------------------------------------


def _slope_db_per_decade(x, fs=16000, band=(100.0, 4000.0)):
    f = np.fft.rfftfreq(len(x), 1 / fs)
    p = np.abs(np.fft.rfft(x)) ** 2
    keep = (f >= band[0]) & (f <= band[1])
    return 10 * np.polyfit(np.log10(f[keep]), np.log10(p[keep]), 1)[0]


@pytest.mark.parametrize(("kind", "slope"), [("white", 0.0), ("pink", -10.0), ("brown", -20.0)])
def test_coloured_noise_spectra_fall_as_their_power_law(kind, slope):
    rng = np.random.default_rng(1)
    slopes = [_slope_db_per_decade(aug.noise(rng, kind, 3200, 16000)) for _ in range(20)]
    assert np.mean(slopes) == pytest.approx(slope, abs=1.5)


def test_babble_and_hum_have_their_spectra_and_unit_rms():
    rng = np.random.default_rng(2)
    f = np.fft.rfftfreq(3200, 1 / 16000)
    for kind in aug.NOISE_KINDS:
        assert np.sqrt(np.mean(aug.noise(rng, kind, 3200, 16000) ** 2)) == pytest.approx(1.0)
    babble = np.abs(np.fft.rfft(aug.noise(rng, "babble", 3200, 16000))) ** 2
    assert babble[f < 4000].sum() > 0.97 * babble.sum()
    hum = np.abs(np.fft.rfft(aug.noise(rng, "hum", 3200, 16000))) ** 2
    fundamental = f[np.argmax(hum * (f < 70))]
    assert 49 <= fundamental <= 61 and hum[f > 700].sum() < 0.05 * hum.sum()
    with pytest.raises(ValueError, match="noise kind must be one of white, pink, brown, babble, hum; got 'rain'"):
        aug.noise(rng, "rain", 100, 16000)


def test_dataset_noise_is_added_at_the_drawn_snr_to_the_clean_segment():
    kinds = {"white": 1, "pink": 1, "brown": 1, "babble": 1, "hum": 1}
    noisy = DistanceDataset(spec(rooms=10, augment={"noise_probability": 1.0, "noise_kinds": kinds}), "train")
    clean = DistanceDataset(spec(rooms=10), "train")
    seen = set()
    for i in range(40):
        x, info = noisy.item(i)
        y, plain_info = clean.item(i)
        n = x.astype(float) - y.astype(float)
        assert 10 * np.log10(np.mean(y.astype(float) ** 2) / np.mean(n**2)) == pytest.approx(info["snr_db"], abs=0.01)
        assert 10.0 <= info["snr_db"] <= 40.0 and plain_info["noise"] is None
        seen.add(info["noise"])
    assert seen == set(kinds)


def test_options_leave_the_rooms_positions_and_labels_as_they_were():
    every = {"sweep_phase": "random", "directivity": [0.6, 1.0], "response_probability": 0.8,
             "highpass_hz": [50.0, 400.0], "lowpass_hz": [5000.0, 8000.0], "noise_probability": 0.9}
    a, b = DistanceDataset(spec(augment=every), "train"), DistanceDataset(spec(), "train")
    for (_, ia), (_, ib) in zip(_samples(a), _samples(b)):
        for key in ("room_dim", "rt60", "mic_xyz", "source_xyz", "distance", "offset", "level_dbfs"):
            assert ia[key] == ib[key]


@pytest.mark.parametrize(
    ("augment", "message"),
    [
        ({"noize": 1}, "unknown key 'noize' for data-set spec 'augment'"),
        ({"noise_kinds": {"pinkish": 1}}, "key 'noise_kinds' of data-set spec 'augment' must be a mapping of some of "
                                          "white, pink, brown, babble, hum to weights >= 0, not all 0"),
        ({"sweep_phase": "cosine"}, "key 'sweep_phase' of data-set spec 'augment' must be a number or 'random'"),
        ({"directivity": [0.5, 1.5]}, "key 'directivity' of data-set spec 'augment' must be [low, high] with "
                                      "0 <= low <= high <= 1"),
        ({"response_probability": 2}, "key 'response_probability' of data-set spec 'augment' must be in [0, 1]"),
        ({"lowpass_hz": [5000.0, 9000.0]}, "augment lowpass_hz (5000.0, 9000.0) must stay at or below fs/2 = 8000 Hz"),
    ],
)
def test_bad_augment_names_key_and_value(augment, message):
    with pytest.raises(ConfigError) as err:
        spec(augment=augment)
    assert message in str(err.value)


def test_wide_data_set_is_split_by_room_and_spans_its_ranges():
    wide = load_dataset_spec("wide")
    rooms = {s: set(wide.split_units(s)[:, 0].tolist()) for s in ("train", "val", "test")}
    assert (len(rooms["train"]), len(rooms["val"]), len(rooms["test"])) == (1800, 100, 100)
    assert not (rooms["train"] & rooms["val"]) and not (rooms["train"] & rooms["test"])
    ds = DistanceDataset(wide, "val")
    infos = [ds.item(i)[1] for i in range(0, len(ds), len(ds) // 150)]
    d = np.array([i["distance"] for i in infos])
    assert d.min() < 0.8 and d.max() > 6.0 and d.min() >= 0.3 - 1e-9
    assert {i["noise"] for i in infos} == {None, *aug.NOISE_KINDS}
    assert 0.2 < np.mean([i["calibrate_t60"] for i in infos]) < 0.5


def test_sabine_rooms_take_the_t60_their_size_and_absorption_give():
    spec = load_dataset_spec("sabine")
    rooms = [spec.room(i) for i in range(300)]
    dry = np.array([validate.min_rt60(dims) for dims, _ in rooms])
    t60 = np.array([t for _, t in rooms])
    lo, hi = spec.rt60
    assert np.all((t60 >= lo - 1e-12) & (t60 <= hi + 1e-12)) and np.all(t60 > dry)
    inside = (t60 > lo + 1e-9) & (t60 < hi - 1e-9)
    alpha = dry[inside] / t60[inside]  # Sabine: T60 = 0.161 V / (S a)
    assert inside.sum() > 150 and alpha.min() >= 0.1 - 1e-9 and alpha.max() <= 0.6 + 1e-9
    assert alpha.min() < 0.12 and alpha.max() > 0.5  # the whole absorption range is drawn
    volume = np.array([np.prod(dims) for dims, _ in rooms])
    small, large = volume < np.quantile(volume, 0.25), volume > np.quantile(volume, 0.75)
    assert np.median(t60[large]) > 3 * np.median(t60[small])  # halls ring longer than offices
    wide = load_dataset_spec("wide")
    assert wide.absorption is None


def test_absorption_and_rt60_clip_exclude_each_other():
    base = {"name": "t", "seed": 1, "rooms": 1, "room_min": [5.9, 6.9, 2.9], "room_max": [5.9, 6.9, 2.9],
            "rt60": [0.2, 2.0], "mic_grid": [2, 2], "sources_per_mic": 2, "absorption": [0.1, 0.6],
            "rt60_clip": True}
    config = parse_config_text("\n".join(f"{k}: {json.dumps(v)}" for k, v in base.items()), source="spec.yaml")
    with pytest.raises(ConfigError, match="absorption and rt60_clip exclude each other"):
        DatasetSpec.from_mapping(config)
    config = parse_config_text("\n".join(f"{k}: {json.dumps(v)}" for k, v in {**base, "rt60_clip": False,
                                                                             "absorption": [0.0, 0.5]}.items()),
                               source="spec.yaml")
    with pytest.raises(ConfigError, match=r"absorption.*0 < low <= high <= 1"):
        DatasetSpec.from_mapping(config)
