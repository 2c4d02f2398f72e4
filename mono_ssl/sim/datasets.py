"""The distance-estimation data sets Sim1-Sim4 (the paper's Table I), generated on the fly.

A data set is a set of rooms (drawn from the data-set seed), a grid of microphones per room and a
number of sources per microphone. Sample ``(room, mic, source)`` is the steady-state reverberant chirp
at the microphone, a random crop of ``segment_seconds``, labelled with the horizontal (2-D)
source-microphone distance in metres. Everything is derived from explicit seeds, never from a global
random state, so a sample is a pure function of (data-set seed, split, index[, epoch]): 500,000 samples
need no disk, DataLoader worker processes produce exactly what the main process would, and test sets are
fixed by their seed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from mono_ssl.config import Param, load_config, parse_params, where
from mono_ssl.errors import ConfigError
from mono_ssl.paths import find_config

from . import augment, validate
from .fram import HIGHPASS_HZ, as_rng, direct_delay_samples, direct_path, draw_images, highpass_response, render
from .signals import chirp, periodic_response, set_rms_dbfs

SPLITS = ("train", "val", "test")
#: Views of a directional data set's sample: as drawn (None) or from an omnidirectional loudspeaker.
VIEWS = (None, "omnidirectional")
_SPLIT_CODE = {name: i for i, name in enumerate(SPLITS)}
# stream tags: each random quantity has its own seed stream so changing one never shifts another
_ROOM, _SAMPLE, _CROP, _MIC_SPLIT, _ROOM_SPLIT, _DRAW = range(6)
_MIC_HEIGHT, _AUGMENT, _NOISE = range(6, 9)
# sub-streams of _AUGMENT, one per option, so that turning one on leaves the others' draws as they were
_PHASE, _DIRECTIVITY, _RESPONSE, _CROSSOVER = range(4)
#: ``room_draw: log``: each dimension's place in its log range is a shared U(0, 1) plus U(-j, j), clipped.
ROOM_ASPECT_JITTER = 0.2
#: ``rt60_clip``: a room's T60 is drawn no shorter than this many times its fully absorbing Sabine T60.
RT60_FLOOR = 1.25


def _ordered_pair(x: Any) -> bool:
    return x[0] <= x[1]


def _t60_mode(x: Any) -> bool:
    return x is True or x is False or x == "mix"


def _range(lo_min: float = 0.0, hi_max: float = math.inf) -> Any:
    return lambda v: lo_min <= v[0] <= v[1] <= hi_max


def _fraction(x: float) -> bool:
    return 0.0 <= x <= 1.0


def _height(x: Any) -> bool:
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        return x > 0
    return (isinstance(x, (list, tuple)) and len(x) == 2 and all(isinstance(v, (int, float)) and
                                                                 not isinstance(v, bool) for v in x)
            and 0 < x[0] <= x[1])


def _noise_weights(x: Any) -> bool:
    return (isinstance(x, Mapping) and len(x) > 0 and set(x) <= set(augment.NOISE_KINDS)
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0 for v in x.values())
            and sum(x.values()) > 0)


_AUGMENT_PARAMS: dict[str, Param] = {
    "sweep_phase": Param(0.0, "float", "the sweep's starting phase (rad): 0 a sine sweep (the project's), 1.5708 "
                                       "a cosine sweep (the paper authors' file), 'random' uniform in [0, 2 pi) "
                                       "per sample", keywords=("random",)),
    "directivity": Param(None, "vector", "range of the loudspeaker pattern's omnidirectional part a (1: omni, "
                                         "0.5: cardioid), drawn per sample, axis a random horizontal direction "
                                         "(null: omnidirectional)", length=2, check=_range(0.0, 1.0),
                         check_doc="[low, high] with 0 <= low <= high <= 1", nullable=True),
    "aim_probability": Param(0.0, "float", "with directivity: fraction of samples whose loudspeaker faces the "
                                           "microphone (within AIM_JITTER_DEG in azimuth), as in a measurement "
                                           "setup, instead of a random direction", check=_fraction,
                             check_doc="in [0, 1]"),
    "directivity_hz": Param(None, "vector", "with directivity: range of the crossover frequency (Hz, log-uniform "
                                           "per sample) above which the pattern holds; below it the loudspeaker "
                                           "is omnidirectional, as a real one is (null: the pattern at every "
                                           "frequency)", length=2, check=_range(1e-9),
                            check_doc="[low, high] with 0 < low <= high", nullable=True),
    "response_probability": Param(0.0, "float", "fraction of samples heard through a random loudspeaker-and-"
                                                "microphone frequency response (0: all ideal)",
                                  check=_fraction, check_doc="in [0, 1]"),
    "eq_db": Param(6.0, "float", "largest gain of each bump of the random smooth equaliser (dB)",
                   check=lambda x: x >= 0, check_doc=">= 0"),
    "highpass_hz": Param(None, "vector", "range of the lower band edge (Hz, log-uniform; null: none)", length=2,
                         check=_range(1e-9), check_doc="[low, high] with 0 < low <= high", nullable=True),
    "lowpass_hz": Param(None, "vector", "range of the upper band edge (Hz, log-uniform; null: none)", length=2,
                        check=_range(1e-9), check_doc="[low, high] with 0 < low <= high", nullable=True),
    "noise_probability": Param(0.0, "float", "fraction of segments with background noise added (0: none)",
                               check=_fraction, check_doc="in [0, 1]"),
    "noise_snr_db": Param((10.0, 40.0), "vector", "SNR range of the noise re. the segment (dB, uniform)", length=2,
                          check=_range(-math.inf), check_doc="[low, high] with low <= high"),
    "noise_kinds": Param({"white": 1.0}, "any", "relative weights of the noise kinds: white, pink, brown, "
                                                "babble, hum", check=_noise_weights,
                         check_doc=f"a mapping of some of {', '.join(augment.NOISE_KINDS)} to weights >= 0, "
                                   f"not all 0"),
}


@dataclass(frozen=True)
class Augment:
    """The variations of a data set beyond the room (``augment:`` of a spec; :mod:`mono_ssl.sim.augment`)."""

    sweep_phase: float | str = 0.0
    directivity: tuple[float, float] | None = None
    aim_probability: float = 0.0
    directivity_hz: tuple[float, float] | None = None
    response_probability: float = 0.0
    eq_db: float = 6.0
    highpass_hz: tuple[float, float] | None = None
    lowpass_hz: tuple[float, float] | None = None
    noise_probability: float = 0.0
    noise_snr_db: tuple[float, float] = (10.0, 40.0)
    noise_kinds: tuple[tuple[str, float], ...] = (("white", 1.0),)

    @classmethod
    def from_mapping(cls, config: Mapping[str, Any]) -> Augment:
        values = parse_params(_AUGMENT_PARAMS, config, owner="data-set spec 'augment'", ignore=())
        if values["directivity_hz"] is not None and values["directivity"] is None:
            raise ConfigError("data-set spec 'augment': directivity_hz needs directivity (the pattern that holds "
                              "above the crossover)")
        values["noise_kinds"] = tuple((str(k), float(v)) for k, v in values["noise_kinds"].items())
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["noise_kinds"] = dict(self.noise_kinds)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


_SIGNAL_PARAMS: dict[str, Param] = {
    "f0": Param(0.0, "float", "chirp start frequency (Hz)", check=lambda x: x >= 0, check_doc=">= 0"),
    "f1": Param(8000.0, "float", "chirp end frequency (Hz)", check=lambda x: x >= 0, check_doc=">= 0"),
    "period": Param(0.1, "float", "chirp period (s)", check=lambda x: x > 0, check_doc="> 0"),
    "level_dbfs": Param((-25.0, -20.0), "vector", "RMS level range of a sample (dBFS)", length=2,
                        check=_ordered_pair, check_doc="[low, high] with low <= high"),
}

SPEC_PARAMS: dict[str, Param] = {
    "name": Param(kind="str", doc="data-set name"),
    "seed": Param(kind="int", doc="data-set seed: rooms, positions, RIRs, crops and splits derive from it",
                  check=lambda x: x >= 0, check_doc=">= 0"),
    "fs": Param(16000, "int", "sampling rate (Hz)", check=lambda x: x > 0, check_doc="> 0"),
    "rooms": Param(kind="int", doc="number of rooms", check=lambda x: x > 0, check_doc="> 0"),
    "room_min": Param(kind="vector", length=3, doc="smallest room (Lx, Ly, Lz) in metres",
                      check=lambda v: min(v) > 0, check_doc="positive lengths"),
    "room_max": Param(kind="vector", length=3, doc="largest room (Lx, Ly, Lz) in metres",
                      check=lambda v: min(v) > 0, check_doc="positive lengths"),
    "room_draw": Param("uniform", "str", "uniform: each dimension uniform between room_min and room_max; log: "
                                         "log-uniform sizes (a shared place in each dimension's log range plus "
                                         "a little of its own), so small offices and halls are as common",
                       choices=("uniform", "log")),
    "rt60": Param(kind="vector", length=2, doc="T60 range (s), drawn uniformly per room",
                  check=lambda v: 0 < v[0] <= v[1], check_doc="[low, high] with 0 < low <= high"),
    "rt60_clip": Param(False, "bool", "draw a room's T60 no shorter than RT60_FLOOR x its fully absorbing Sabine "
                                      "T60, so that one range fits rooms of every size"),
    "absorption": Param(None, "vector", "instead of a uniform T60: the walls' mean absorption coefficient range "
                                        "[low, high], drawn log-uniformly per room, and the T60 Sabine's for the "
                                        "room's size, clipped into rt60 (a small room is then drier than a hall)",
                        length=2, check=lambda v: 0 < v[0] <= v[1] <= 1,
                        check_doc="null, or [low, high] with 0 < low <= high <= 1", nullable=True),
    "mic_grid": Param(kind="vector", length=2, doc="microphones per room as an (nx, ny) grid",
                      check=lambda v: all(x >= 1 and x == int(x) for x in v), check_doc="two positive integers"),
    "mic_wall_margin": Param(0.5, "float", "grid distance from the walls (m)", check=lambda x: x > 0,
                             check_doc="> 0"),
    "mic_height": Param(1.5, "any", "microphone height (m), or a [low, high] range drawn per microphone position",
                        check=_height, check_doc="> 0, or [low, high] with 0 < low <= high"),
    "sources_per_mic": Param(kind="int", doc="sources per microphone", check=lambda x: x > 0, check_doc="> 0"),
    "source_height": Param((0.5, 2.0), "vector", "source height range (m)", length=2,
                           check=lambda v: 0 < v[0] <= v[1], check_doc="[low, high] with 0 < low <= high"),
    "source_distance": Param((0.1, 6.0), "vector", "horizontal source distance range (m)", length=2,
                             check=lambda v: 0 < v[0] <= v[1], check_doc="[low, high] with 0 < low <= high"),
    "source_wall_margin": Param(0.1, "float", "closest a source comes to a wall (m)", check=lambda x: x > 0,
                                check_doc="> 0"),
    "split_by": Param("mic", "str", "split unit: microphone positions within rooms, or whole rooms",
                      choices=("mic", "room")),
    "split_fractions": Param((0.8, 0.05, 0.15), "vector", "train / val / test fractions", length=3,
                             check=lambda v: min(v) >= 0 and abs(sum(v) - 1) < 1e-9,
                             check_doc="three non-negative fractions summing to 1"),
    "segment_seconds": Param(0.2, "float", "length of a sample (s)", check=lambda x: x > 0, check_doc="> 0"),
    "calibrate_t60": Param(False, "any", "RIR mode: false (published FRAM-RIR), true (calibrated T60) or mix",
                           check=_t60_mode, check_doc="true, false or 'mix'"),
    "calibrated_fraction": Param(0.5, "float", "with calibrate_t60 mix: the fraction of samples in the "
                                               "T60-calibrated mode", check=_fraction, check_doc="in [0, 1]"),
    "calibrated_above": Param(None, "float", "with calibrate_t60 mix: rooms whose T60 exceeds this (s) take the "
                                           "T60-calibrated mode in every sample (null: the drawn mix in every room)",
                              nullable=True, check=lambda x: x > 0, check_doc="> 0"),
    "method": Param("fram", "str", "RIR simulator", choices=("fram", "ism")),
    "signal": Param({}, "mapping", "the source chirp: f0, f1, period, level_dbfs"),
    "augment": Param({}, "mapping", "variations beyond the room: " + ", ".join(_AUGMENT_PARAMS)),
}


@dataclass(frozen=True)
class DatasetSpec:
    """A data set's declaration (see ``configs/sim/*.yaml``; units metres, seconds, hertz)."""

    name: str
    seed: int
    fs: int
    rooms: int
    room_min: tuple[float, float, float]
    room_max: tuple[float, float, float]
    room_draw: str
    rt60: tuple[float, float]
    rt60_clip: bool
    absorption: tuple[float, float] | None
    mic_grid: tuple[int, int]
    mic_wall_margin: float
    mic_height: float | tuple[float, float]
    sources_per_mic: int
    source_height: tuple[float, float]
    source_distance: tuple[float, float]
    source_wall_margin: float
    split_by: str
    split_fractions: tuple[float, float, float]
    segment_seconds: float
    calibrate_t60: bool | str
    calibrated_fraction: float
    calibrated_above: float | None
    method: str
    augment: Augment
    f0: float
    f1: float
    period: float
    level_dbfs: tuple[float, float]

    @classmethod
    def from_mapping(cls, config: Mapping[str, Any]) -> DatasetSpec:
        """Build a spec from a mapping (a loaded YAML); ConfigError naming the bad key and where it is."""
        values = parse_params(SPEC_PARAMS, config, owner="data-set spec", ignore=())
        signal = parse_params(_SIGNAL_PARAMS, values.pop("signal"), owner="data-set spec 'signal'", ignore=())
        values["mic_grid"] = tuple(int(v) for v in values["mic_grid"])
        if not isinstance(values["mic_height"], (int, float)):
            values["mic_height"] = tuple(float(v) for v in values["mic_height"])
        values["augment"] = Augment.from_mapping(values["augment"])
        if any(lo > hi for lo, hi in zip(values["room_min"], values["room_max"])):
            raise ConfigError(f"{where(config, 'room_max')}: room_max {values['room_max']!r} must be >= room_min "
                              f"{values['room_min']!r} in every dimension")
        spec = cls(**values, **signal)
        spec._check(config)
        return spec

    def _check(self, config: Mapping[str, Any]) -> None:
        smallest = np.asarray(self.room_min)
        shortest = validate.min_rt60(np.asarray(self.room_max)) * (RT60_FLOOR if self.rt60_clip else 1.0)
        if self.absorption is not None and self.rt60_clip:
            raise ConfigError(f"{where(config, 'absorption')}: absorption and rt60_clip exclude each other (with "
                              f"absorption every room's T60 follows its size)")
        if self.rt60[1 if (self.rt60_clip or self.absorption is not None) else 0] < shortest:
            raise ConfigError(f"{where(config, 'rt60')}: rt60 {self.rt60!r} is shorter than the largest room "
                              f"{self.room_max!r} allows ({shortest:.3f} s)")
        if 2 * self.mic_wall_margin >= min(smallest[:2]) or not 0 < np.max(self.mic_height) < smallest[2]:
            raise ConfigError(f"{where(config, 'mic_wall_margin')}: microphones (margin {self.mic_wall_margin!r} m, "
                              f"height {self.mic_height!r} m) do not fit the smallest room {self.room_min!r}")
        if self.source_height[0] >= smallest[2] - self.source_wall_margin or \
                2 * self.source_wall_margin >= min(smallest[:2]):
            raise ConfigError(f"{where(config, 'source_height')}: sources (height {self.source_height!r} m, margin "
                              f"{self.source_wall_margin!r} m) do not fit the smallest room {self.room_min!r}")
        chirp(self.fs, self.f0, self.f1, self.period)  # raises on a bad band or period
        a = self.augment
        if a.lowpass_hz is not None and a.lowpass_hz[1] > self.fs / 2:
            raise ConfigError(f"{where(config, 'augment')}: augment lowpass_hz {a.lowpass_hz!r} must stay at or "
                              f"below fs/2 = {self.fs / 2:g} Hz")
        if a.directivity is not None and self.method != "fram":
            raise ConfigError(f"{where(config, 'augment')}: augment directivity needs method 'fram', not "
                              f"{self.method!r}")

    @property
    def n_mics(self) -> int:
        return self.mic_grid[0] * self.mic_grid[1]

    @property
    def n_samples(self) -> int:
        """Samples over all splits."""
        return self.rooms * self.n_mics * self.sources_per_mic

    def room(self, index: int) -> tuple[np.ndarray, float]:
        """Room ``index``'s dimensions (3,) in metres and T60 in seconds.

        ``room_draw: uniform``: each dimension uniform in ``[room_min, room_max]``. ``log``:
        ``room_min * (room_max / room_min) ** u`` with ``u_i = clip(u0 + e_i, 0, 1)``, ``u0 ~ U(0, 1)`` shared
        and ``e_i ~ U(-ROOM_ASPECT_JITTER, ROOM_ASPECT_JITTER)``. The T60 is uniform in ``rt60``, or with
        ``rt60_clip`` in ``[max(rt60[0], RT60_FLOOR * Sabine's fully absorbing T60), rt60[1]]``. With
        ``absorption`` it is Sabine's ``T60 = 0.161 V / (S ā)`` for a mean absorption ``ā`` log-uniform in
        ``absorption``, clipped into ``rt60`` and kept above the fully absorbing ``0.161 V / S``.
        """
        rng = np.random.default_rng([self.seed, _ROOM, index])
        if self.room_draw == "log":
            lo, hi = np.asarray(self.room_min), np.asarray(self.room_max)
            u = np.clip(rng.uniform() + rng.uniform(-ROOM_ASPECT_JITTER, ROOM_ASPECT_JITTER, 3), 0.0, 1.0)
            dims = lo * (hi / lo) ** u
        else:
            dims = rng.uniform(self.room_min, self.room_max)
        if self.absorption is not None:
            lo_a, hi_a = self.absorption
            alpha = lo_a * (hi_a / lo_a) ** rng.uniform()
            dry = validate.min_rt60(dims)
            return dims, float(max(min(max(dry / alpha, self.rt60[0]), self.rt60[1]), 1.01 * dry))
        low = max(self.rt60[0], RT60_FLOOR * validate.min_rt60(dims)) if self.rt60_clip else self.rt60[0]
        return dims, float(rng.uniform(low, self.rt60[1]))

    def mic_position(self, dims: np.ndarray, mic: int, room: int = 0) -> np.ndarray:
        """Microphone ``mic`` of room ``room``'s grid: (x, y, z) in metres; with a ``mic_height`` range the
        height is drawn uniformly per (room, microphone)."""
        nx, ny = self.mic_grid
        ix, iy = divmod(mic, ny)
        m = self.mic_wall_margin

        def axis(n: int, length: float, i: int) -> float:
            return length / 2 if n == 1 else m + (length - 2 * m) * i / (n - 1)

        if isinstance(self.mic_height, tuple):
            height = float(np.random.default_rng([self.seed, _MIC_HEIGHT, room, mic]).uniform(*self.mic_height))
        else:
            height = self.mic_height
        return np.array([axis(nx, dims[0], ix), axis(ny, dims[1], iy), height])

    def split_units(self, split: str) -> np.ndarray:
        """The (room, mic) pairs (n, 2) of ``split``, in a fixed order."""
        if split not in SPLITS:
            raise ConfigError(f"split must be one of {', '.join(SPLITS)}; got {split!r}")
        k = _SPLIT_CODE[split]
        if self.split_by == "room":
            order = np.random.default_rng([self.seed, _ROOM_SPLIT]).permutation(self.rooms)
            lo, hi = _bounds(self.rooms, self.split_fractions, k)
            rooms = np.sort(order[lo:hi])
            return np.array([(r, m) for r in rooms for m in range(self.n_mics)], dtype=np.int64).reshape(-1, 2)
        units = []
        lo, hi = _bounds(self.n_mics, self.split_fractions, k)
        for r in range(self.rooms):
            order = np.random.default_rng([self.seed, _MIC_SPLIT, r]).permutation(self.n_mics)
            units.extend((r, int(m)) for m in np.sort(order[lo:hi]))
        return np.array(units, dtype=np.int64).reshape(-1, 2)


def _bounds(n: int, fractions: tuple[float, float, float], k: int) -> tuple[int, int]:
    """Start and end of part ``k`` when ``n`` items are cut by ``fractions`` (rounded cumulatively)."""
    cum = np.concatenate([[0.0], np.cumsum(fractions)])
    edges = np.rint(cum * n).astype(int)
    edges[-1] = n
    return int(edges[k]), int(edges[k + 1])


def load_dataset_spec(name_or_path: str | Path) -> DatasetSpec:
    """A data-set spec from a YAML file, or a shipped name ``sim1`` .. ``sim4`` (``configs/sim/``)."""
    return DatasetSpec.from_mapping(load_config(find_config(name_or_path, "sim")))


def place_source(rng: np.random.Generator, spec: DatasetSpec, dims: np.ndarray, mic: np.ndarray) -> np.ndarray:
    """A source (x, y, z) at a horizontal distance uniform in the feasible part of ``source_distance``.

    The distance is capped at the farthest point the room allows (its inset rectangle's farthest
    corner); the azimuth is uniform among the directions that keep the source inside.
    """
    m = spec.source_wall_margin
    lo_xy, hi_xy = np.array([m, m]), dims[:2] - m
    corners = np.array([[x, y] for x in (lo_xy[0], hi_xy[0]) for y in (lo_xy[1], hi_xy[1])])
    far = float(np.max(np.linalg.norm(corners - mic[:2], axis=1)))
    d_lo, d_hi = spec.source_distance
    d_hi = min(d_hi, far)
    d_lo = min(d_lo, d_hi)
    d = rng.uniform(d_lo, d_hi)
    az = rng.uniform(-np.pi, np.pi, 64)
    xy = mic[:2] + d * np.column_stack([np.cos(az), np.sin(az)])
    ok = np.all((xy >= lo_xy) & (xy <= hi_xy), axis=1)
    if np.any(ok):
        point = xy[int(np.argmax(ok))]
    else:  # a narrow feasible arc: go towards the farthest corner, which the convex rectangle contains
        corner = corners[int(np.argmax(np.linalg.norm(corners - mic[:2], axis=1)))]
        point = mic[:2] + d * (corner - mic[:2]) / np.linalg.norm(corner - mic[:2])
    z_hi = min(spec.source_height[1], dims[2] - m)
    z = rng.uniform(spec.source_height[0], z_hi)
    return np.array([point[0], point[1], z])


class DistanceDataset(Dataset):
    """A ``torch.utils.data.Dataset`` of (audio, horizontal distance) pairs generated on the fly.

    ``spec`` a :class:`DatasetSpec` or a name/path for :func:`load_dataset_spec`; ``split`` one of
    train / val / test; ``segment_seconds`` overrides the spec's sample length; ``length`` sets the
    number of samples per epoch, each drawn at random (with the epoch, see :meth:`set_epoch`) from the
    whole split; ``calibrate_t60`` overrides the spec's RIR mode (``False``, ``True`` or ``"mix"``: the
    mode drawn per sample, fixed for that sample); ``cache_mb`` keeps up to that many MiB of rendered
    steady-state responses in memory (per process), so a sample drawn again costs a crop instead of
    an RIR render (about 1 ms): a training run draws each Sim1 sample about 13 times an hour.

    ``__getitem__(i)`` returns ``(audio, distance)``: a float32 tensor (n,) at ``spec.fs`` with an RMS
    drawn in ``spec.level_dbfs`` and a float32 0-d tensor in metres. The RIR of a sample depends on the
    data-set seed and its (room, mic, source) only; the crop offset and level also on the index and
    epoch. With ``persistent_workers=False`` (the default) a DataLoader re-sends the dataset to its
    workers every epoch, so :meth:`set_epoch` in the main process reaches them.

    The spec's ``augment`` options (:class:`Augment`, :mod:`mono_ssl.sim.augment`) act per sample (the
    sweep phase, the loudspeaker's directivity and the device response, so a cached response holds them)
    or per segment (the background noise, drawn with the crop), each from its own seed stream: a spec
    without them gives exactly the samples it gave before they existed.

    ``teacher_view="omnidirectional"`` (a spec with ``augment: directivity`` only) makes ``__getitem__``
    return ``(audio, distance, omni)``: ``omni`` is the same segment (images, crop, level, device response,
    noise and SNR) from an omnidirectional loudspeaker (direct-path gain 1 at every frequency), for
    distillation whose teachers hear what they were trained on while the student hears the directional
    loudspeaker (:func:`mono_ssl.training.loop.train`, ``teachers_hear``). ``view`` makes that
    omnidirectional segment the data set's own ``audio``.
    """

    def __init__(self, spec: DatasetSpec | str | Path, split: str = "train", segment_seconds: float | None = None,
                 length: int | None = None, calibrate_t60: bool | str | None = None, cache_mb: float = 0.0,
                 teacher_view: str | None = None, view: str | None = None) -> None:
        self.spec = spec if isinstance(spec, DatasetSpec) else load_dataset_spec(spec)
        for key, value in (("teacher_view", teacher_view), ("view", view)):
            if value not in VIEWS:
                raise ConfigError(f"{key} must be one of {', '.join(map(repr, VIEWS))}, got {value!r}")
            if value is not None and self.spec.augment.directivity is None:
                raise ConfigError(f"{key}={value!r} needs a data set whose loudspeakers are directional (augment: "
                                  f"directivity); {self.spec.name!r} has only omnidirectional ones, so the view "
                                  f"would be the same audio")
        self.teacher_view, self.view = teacher_view, view
        if split not in SPLITS:
            raise ConfigError(f"split must be one of {', '.join(SPLITS)}; got {split!r}")
        self.split = split
        seconds = self.spec.segment_seconds if segment_seconds is None else segment_seconds
        if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not seconds > 0:
            raise ConfigError(f"segment_seconds must be > 0 s, got {segment_seconds!r}")
        self.segment_samples = int(round(seconds * self.spec.fs))
        if self.segment_samples < 1:
            raise ConfigError(f"segment_seconds={segment_seconds!r} gives no samples at fs={self.spec.fs}")
        mode = self.spec.calibrate_t60 if calibrate_t60 is None else calibrate_t60
        if not _t60_mode(mode):
            raise ConfigError(f"calibrate_t60 must be True, False, 'mix' or None, got {calibrate_t60!r}")
        self.calibrate_t60 = mode
        self.units = self.spec.split_units(split)
        self.n_split = len(self.units) * self.spec.sources_per_mic
        if length is not None and (isinstance(length, bool) or not isinstance(length, int) or length <= 0):
            raise ConfigError(f"length must be a positive integer or None, got {length!r}")
        self.length = length
        self.epoch = 0
        self._chirp = chirp(self.spec.fs, self.spec.f0, self.spec.f1, self.spec.period)
        self._chirp_cos = chirp(self.spec.fs, self.spec.f0, self.spec.f1, self.spec.period, phase=math.pi / 2)
        self._highpass = highpass_response(self.spec.fs, len(self._chirp))
        self._rooms: dict[int, tuple[np.ndarray, float]] = {}
        if isinstance(cache_mb, bool) or not isinstance(cache_mb, (int, float)) or not cache_mb >= 0:
            raise ConfigError(f"cache_mb must be a number of MiB >= 0, got {cache_mb!r}")
        # One cached response is a float64 period of the chirp; the cache stops growing when full.
        self._cache_limit = int(cache_mb * 2**20) // (8 * len(self._chirp))
        self._responses: dict[tuple[int, bool], np.ndarray] = {}

    def __len__(self) -> int:
        return self.n_split if self.length is None else self.length

    def set_epoch(self, epoch: int) -> None:
        """Draw new crops (and, with ``length``, new samples) for ``epoch``."""
        self.epoch = int(epoch)

    def _room(self, r: int) -> tuple[np.ndarray, float]:
        if r not in self._rooms:
            self._rooms[r] = self.spec.room(r)
        return self._rooms[r]

    def sample_id(self, index: int) -> int:
        """The split-wide sample number behind ``index`` (the identity unless ``length`` is set)."""
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for a {self.split} split of {len(self)} samples")
        if self.length is None:
            return int(index)
        rng = np.random.default_rng([self.spec.seed, _DRAW, _SPLIT_CODE[self.split], self.epoch, index])
        return int(rng.integers(self.n_split))

    def geometry(self, sample: int) -> dict[str, Any]:
        """Room, positions and RIR mode of split-wide sample ``sample`` (no audio)."""
        s = self.spec
        unit, src = divmod(sample, s.sources_per_mic)
        room, mic = (int(v) for v in self.units[unit])
        dims, rt60 = self._room(room)
        mic_xyz = s.mic_position(dims, mic, room)
        rng = np.random.default_rng([s.seed, _SAMPLE, room, mic, src])
        mode_draw = rng.random()
        if self.calibrate_t60 == "mix":
            calibrated = bool(mode_draw < s.calibrated_fraction
                              or (s.calibrated_above is not None and rt60 > s.calibrated_above))
        else:
            calibrated = bool(self.calibrate_t60)
        source_xyz = place_source(rng, s, dims, mic_xyz)
        info = {"room": room, "mic": mic, "source": src, "room_dim": dims, "rt60": rt60, "mic_xyz": mic_xyz,
                "source_xyz": source_xyz, "calibrate_t60": calibrated,
                "distance": float(np.hypot(*(source_xyz[:2] - mic_xyz[:2]))), "_rng": rng}
        info.update(self._sample_augment(room, mic, src, source_xyz, mic_xyz))
        return info

    def _sample_augment(self, room: int, mic: int, src: int, source_xyz: np.ndarray, mic_xyz: np.ndarray
                        ) -> dict[str, Any]:
        """The per-sample variations (sweep phase, direct-path gain, device response) of a sample."""
        a, seed = self.spec.augment, self.spec.seed

        def stream(option: int) -> np.random.Generator:
            return np.random.default_rng([seed, _AUGMENT, option, room, mic, src])

        phase = float(stream(_PHASE).uniform(0.0, 2 * math.pi)) if a.sweep_phase == "random" else a.sweep_phase
        gain = 1.0 if a.directivity is None else augment.direct_gain(stream(_DIRECTIVITY), a.directivity,
                                                                     source_xyz, mic_xyz, a.aim_probability)
        out: dict[str, Any] = {"sweep_phase": phase, "direct_gain": gain, "device_response": False}
        if a.directivity is not None and a.directivity_hz is not None:
            low, high = a.directivity_hz
            out["directivity_hz"] = float(math.exp(stream(_CROSSOVER).uniform(math.log(low), math.log(high))))
        if a.response_probability > 0:
            rng = stream(_RESPONSE)
            out["device_response"] = bool(rng.random() < a.response_probability)
            out["_response_rng"] = rng
        return out

    def rir(self, info: Mapping[str, Any], highpass: bool = True) -> np.ndarray:
        """The RIR (n,) of a sample described by :meth:`geometry`; ``highpass=False`` leaves out
        FRAM-RIR's 80 Hz high-pass (the steady-state path applies it in the frequency domain)."""
        s = self.spec
        if s.method == "ism":
            from .ism import ism_rir

            return ism_rir(info["room_dim"], info["rt60"], info["source_xyz"], info["mic_xyz"][None], fs=s.fs)[0]
        src, mic = info["source_xyz"][None], info["mic_xyz"][None]
        draws = draw_images(as_rng(info["_rng"]), 1, directions=False)
        return render(info["room_dim"], info["rt60"], src, mic, np.zeros(1, dtype=np.intp), mic, draws, s.fs,
                      info["calibrate_t60"], highpass_hz=HIGHPASS_HZ if highpass else None,
                      direct_gain=info.get("direct_gain", 1.0))[0]

    def response(self, info: Mapping[str, Any]) -> np.ndarray:
        """One period (float64, the chirp's length) of the steady-state microphone signal of a sample
        described by :meth:`geometry`: the periodic chirp (at the sample's sweep phase) through its RIR and,
        where the sample has one, the device response."""
        s, period = self.spec, self._chirp
        if info.get("sweep_phase", 0.0) != 0.0:
            period = augment.phased_period(self._chirp, self._chirp_cos, info["sweep_phase"])
        transfer = self._highpass if s.method == "fram" else None
        if info.get("device_response"):
            a = s.augment
            device = augment.device_response(info["_response_rng"], s.fs, len(period), a.eq_db, a.highpass_hz,
                                             a.lowpass_hz)
            transfer = device if transfer is None else transfer * device
        if s.method != "fram":
            return periodic_response(self.rir(info), period, transfer)
        out = periodic_response(self.rir(info, highpass=False), period, transfer)
        gain, crossover = info.get("direct_gain", 1.0), info.get("directivity_hz")
        if crossover is not None and gain != 1.0:
            # the direct path was rendered with the high-frequency gain g; below the crossover it is
            # omnidirectional: add (1 - g)(1 - w(f)) times the unit direct path, placed as render places it
            unit = direct_path(info["source_xyz"][None], info["mic_xyz"][None], s.fs)[0]
            low = (1.0 - gain) * (1.0 - augment.directivity_weight(s.fs, len(period), crossover))
            out = out + periodic_response(unit, period, low if transfer is None else low * transfer)
        return out

    def item(self, index: int) -> tuple[np.ndarray, dict[str, Any]]:
        """Sample ``index`` as float32 numpy audio and a dict of its ground truth (JSON-friendly values)."""
        audio, info = self._render(index, self.view is not None)
        info.pop("_rng")
        info.pop("_response_rng", None)
        info.update(index=int(index),
                    direct_delay=float(direct_delay_samples(info["source_xyz"], info["mic_xyz"], self.spec.fs)[0]))
        for key in ("room_dim", "mic_xyz", "source_xyz"):
            info[key] = [float(v) for v in info[key]]
        return audio, info

    def omnidirectional_item(self, index: int) -> np.ndarray:
        """The segment :meth:`item` gives for ``index``, from an omnidirectional loudspeaker (float32)."""
        return self._render(index, True)[0]

    def _render(self, index: int, omni: bool) -> tuple[np.ndarray, dict[str, Any]]:
        """The segment of ``index`` (from an omnidirectional loudspeaker if ``omni``) and its sample's geometry
        with what the segment drew (the geometry's generators included, consumed)."""
        sample = self.sample_id(index)
        info = self.geometry(sample)
        if omni:
            info = _omnidirectional(info)
        audio, extra = self._segment(index, self._period(sample, info, omni))
        info.update(extra, sample=sample)
        return audio, info

    def _period(self, sample: int, info: dict[str, Any], omni: bool) -> np.ndarray:
        """One period of the steady-state response of ``sample`` (``info`` its geometry), cached."""
        key = (sample, omni)
        period = self._responses.get(key)
        if period is None:
            period = self.response(info)
            if len(self._responses) < self._cache_limit:
                self._responses[key] = period
        return period

    def _segment(self, index: int, period: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """The crop of ``period`` for ``index`` at its level, with its noise: float32 audio and what was drawn
        (which depends on the index and epoch alone, so two views of one sample get the same draws)."""
        crop = np.random.default_rng([self.spec.seed, _CROP, _SPLIT_CODE[self.split], self.epoch, index])
        offset = int(crop.integers(len(period)))
        level = float(crop.uniform(*self.spec.level_dbfs))
        audio = period[(offset + np.arange(self.segment_samples)) % len(period)]
        audio = set_rms_dbfs(audio, level)
        noise_kind, snr_db = None, None
        a = self.spec.augment
        if a.noise_probability > 0:
            rng = np.random.default_rng([self.spec.seed, _NOISE, _SPLIT_CODE[self.split], self.epoch, index])
            if rng.random() < a.noise_probability:
                noise_kind = augment.choose(rng, dict(a.noise_kinds))
                snr_db = float(rng.uniform(*a.noise_snr_db))
                rms = float(np.sqrt(np.mean(audio**2)))
                audio = audio + augment.noise(rng, noise_kind, len(audio), self.spec.fs) * rms / 10 ** (snr_db / 20)
        return audio.astype(np.float32), {"noise": noise_kind, "snr_db": snr_db, "offset": offset,
                                          "level_dbfs": level}

    def __getitem__(self, index: int) -> tuple[torch.Tensor, ...]:
        audio, info = self.item(int(index))
        distance = torch.tensor(info["distance"], dtype=torch.float32)
        if self.teacher_view is None:
            return torch.from_numpy(audio), distance
        return torch.from_numpy(audio), distance, torch.from_numpy(self.omnidirectional_item(int(index)))


def _omnidirectional(info: dict[str, Any]) -> dict[str, Any]:
    """A sample's geometry (:meth:`DistanceDataset.geometry`) with its loudspeaker omnidirectional."""
    out = dict(info, direct_gain=1.0)
    out.pop("directivity_hz", None)
    return out


def describe(spec: DatasetSpec) -> dict[str, Any]:
    """JSON-friendly summary of a spec: every field plus per-split sample counts."""
    out: dict[str, Any] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in spec.__dict__.items()}
    out["augment"] = spec.augment.to_dict()
    for split in SPLITS:
        out[f"n_{split}"] = int(len(spec.split_units(split)) * spec.sources_per_mic)
    return out

