"""ROS bags in and out: audio and robot poses from a ROS 1 ``.bag`` or a ROS 2 bag (sqlite3 ``.db3`` or
``.mcap`` storage), and the estimates written back as a bag. Needs the optional ``rosbags`` package.

**Audio** is ``audio_common_msgs/msg/AudioData`` (``uint8[] data``) or ``AudioDataStamped`` (a
``std_msgs/Header`` and an ``AudioData``), interleaved frames of ``channels`` samples in the
``sample_format`` of the bag's ``audio_common_msgs/msg/AudioInfo`` topic (uncompressed: coding format
``wave``/``raw``/``pcm``). Integer samples scale to [-1, 1) as soundfile reads them (``x / 2**(bits - 1)``;
``U8``: ``(x - 128) / 128``).

**The audio clock.** Chunk ``i`` holds ``c_i`` frames; ``N_i = c_0 + ... + c_{i-1}`` frames precede it.
Each chunk has one time ``tau_i``: its header stamp, taken as the time of its first frame (the ROS
convention for sensor data), so that it refers to frame ``r_i = N_i``; or, unstamped, the bag's receive
time, taken as the time its last frame was captured plus a non-negative transport delay, so that it refers
to ``r_i = N_i + c_i``. Frames are placed by their count, never by the individual times: frame ``n`` is at
``tau(n) = b + a n``, the line that lies below every ``(r_i, tau_i)`` and minimises the summed residuals
``tau_i - b - a r_i >= 0`` (delays are never negative, so the lower envelope is what jitter cannot move:
the line through the chunks that arrived promptly; a linear programme solved exactly, its optimum lies on
an edge of the points' lower convex hull). ``1 / a`` is the stream's rate on the bag's clock; it must lie
within :data:`MAX_RATE_ERROR` of the ``AudioInfo`` rate ``fs``. The pipeline's clock puts frame ``n`` at
``t0 + n / fs`` (``t0 = b``, the first frame's time); bag time ``tau`` maps onto it as
``t = t0 + (tau - t0) / (a fs)``, and the poses are mapped so, which corrects the drift between the
sample count and the bag's clock exactly.

**Gaps.** Consecutive chunks whose times advance by more than their frame count accounts for, by over
:func:`gap_tolerance` (half a typical chunk, at least :data:`MIN_GAP` s: a dropped message is at least a
chunk long, jitter must stay below half of one), are separated by a gap. The audio is then returned as
contiguous pieces (``pieces``: first sample index, start time), one line fitted to all of them with a
common slope and an offset each (a gap the fit leaves no room for, the next piece starting before the
previous one ends, was jitter: those pieces are joined and the line refitted). The pipeline restarts its
buffer at every piece, so segments spanning a gap are skipped (and counted in :class:`AudioGaps`), never
zero-filled.

**Poses** are ``nav_msgs/msg/Odometry``, ``geometry_msgs/msg/PoseStamped``,
``geometry_msgs/msg/PoseWithCovarianceStamped`` (header stamps), or ``tf2_msgs/msg/TFMessage`` transforms
between one parent and child frame; ``(x, y)`` from the position, ``theta`` the yaw of the quaternion.

Times are seconds, positions metres, angles radians. A missing file or topic is a
:class:`~mono_ssl.errors.UserError`; malformed contents a :class:`~mono_ssl.errors.MeasurementError`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from .errors import ConfigError, MeasurementError, UserError
from .io import yaw_from_quaternion
from .trajectories import Trajectory

AUDIO_DATA = "audio_common_msgs/msg/AudioData"
AUDIO_DATA_STAMPED = "audio_common_msgs/msg/AudioDataStamped"
AUDIO_INFO = "audio_common_msgs/msg/AudioInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
AUDIO_TYPES = (AUDIO_DATA, AUDIO_DATA_STAMPED)
POSE_TYPES = (ODOMETRY, POSE_STAMPED, POSE_COV_STAMPED, TF_MESSAGE)

#: Message definitions (ROS ``.msg`` text) that the stock type stores lack.
MSG_DEFINITIONS = {
    AUDIO_DATA: "uint8[] data\n",
    AUDIO_INFO: "uint8 channels\nuint32 sample_rate\nstring sample_format\nuint32 bitrate\nstring coding_format\n",
    AUDIO_DATA_STAMPED: "std_msgs/Header header\naudio_common_msgs/AudioData audio\n",
    TF_MESSAGE: "geometry_msgs/TransformStamped[] transforms\n",
}

#: ``AudioInfo.sample_format`` -> (numpy dtype, full scale of an integer format; None: float).
SAMPLE_FORMATS: dict[str, tuple[str, int | None]] = {
    "U8": ("u1", 128), "S8": ("i1", 128), "S16LE": ("<i2", 2**15), "S16BE": (">i2", 2**15),
    "S32LE": ("<i4", 2**31), "S32BE": (">i4", 2**31), "F32LE": ("<f4", None), "F32BE": (">f4", None),
    "F64LE": ("<f8", None), "F64BE": (">f8", None),
}
CODING_FORMATS = ("wave", "raw", "pcm", "")
INFO_FIELDS = ("channels", "sample_rate", "sample_format", "bitrate", "coding_format")
#: The largest relative difference between the stream's rate on the bag's clock and its stated rate.
MAX_RATE_ERROR = 0.01
#: The shortest gap told from jitter, s.
MIN_GAP = 0.02
#: Segment and gap sharing less than this (s) do not overlap (a segment ending where a gap starts).
OVERLAP_EPS = 1e-6
INSTALL_HINT = 'reading ROS bags needs the rosbags package: pip install -e ".[ros]"'
_TOPIC_NAME = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")


def _rosbags() -> Any:
    try:
        import rosbags.highlevel  # noqa: F401
        import rosbags.rosbag1
        import rosbags.rosbag2
        import rosbags.typesys
    except ImportError:
        raise UserError(INSTALL_HINT) from None
    return rosbags


def typestore(ros2: bool = True) -> Any:
    """A rosbags typestore (ROS 2 Humble or ROS 1 Noetic) with the audio_common_msgs types (and, for ROS 1,
    tf2_msgs/msg/TFMessage) registered."""
    typesys = _rosbags().typesys
    store = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE if ros2 else typesys.Stores.ROS1_NOETIC)
    types: dict[str, Any] = {}
    for name, text in MSG_DEFINITIONS.items():
        if name not in store.fielddefs:
            types.update(typesys.get_types_from_msg(text, name))
    store.register(types)
    return store


# ----------------------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class AudioGaps:
    """The stretches of audio missing from a bag: ``intervals`` ``(start, end)`` s on the pipeline's clock."""

    intervals: tuple[tuple[float, float], ...] = ()

    @property
    def count(self) -> int:
        return len(self.intervals)

    @property
    def missing_seconds(self) -> float:
        return float(sum(end - start for start, end in self.intervals))

    def affected_segments(self, start: float, end: float, window: float, hop: float) -> int:
        """Segments of the uninterrupted grid over ``start..end`` (s; a ``window``-s segment every ``hop`` s
        from ``start``) that overlap a gap by more than :data:`OVERLAP_EPS`: those the gaps cost, which the
        pipeline skips."""
        if not self.intervals or end - start < window:
            return 0
        starts = start + hop * np.arange(int(math.floor((end - start - window) / hop + 1e-9)) + 1)
        hit = np.zeros(len(starts), dtype=bool)
        for g0, g1 in self.intervals:
            hit |= (starts < g1 - OVERLAP_EPS) & (starts + window > g0 + OVERLAP_EPS)
        return int(hit.sum())


@dataclass(frozen=True)
class BagRecording:
    """What :func:`read_bag` returns.

    ``audio`` (N,) holds the recorded samples of the configured channel (float64, [-1, 1]) at ``fs`` Hz,
    the contiguous ``pieces`` one after another: ``(first sample index, start time s)`` each, the first
    at ``(0, start_time)``. ``trajectory`` is the poses, on the pipeline's clock (see the module
    docstring), in frame ``frame_id``; :meth:`bag_time` maps a pipeline time back onto the bag's clock.
    ``rate`` is the stream's measured rate on the bag's clock, Hz.
    """

    path: Path
    storage: str
    audio: np.ndarray
    fs: int
    start_time: float
    pieces: tuple[tuple[int, float], ...]
    trajectory: Trajectory
    gaps: AudioGaps
    frame_id: str
    rate: float
    audio_topic: str
    info_topic: str
    pose_topic: str

    @property
    def end_time(self) -> float:
        """Time (s, pipeline clock) just after the last sample."""
        first, start = self.pieces[-1]
        return start + (len(self.audio) - first) / self.fs

    def bag_time(self, t: float | np.ndarray) -> float | np.ndarray:
        """The bag-clock time of pipeline time ``t``: ``t0 + (t - t0) fs / rate``."""
        return self.start_time + (np.asarray(t, dtype=float) - self.start_time) * (self.fs / self.rate)


def _storage_name(path: Path) -> str:
    if path.suffix == ".bag":
        return "ROS 1"
    if path.is_dir():
        files = {p.suffix for p in path.iterdir()}
        kind = "mcap" if ".mcap" in files else "sqlite3" if ".db3" in files else "?"
    else:
        kind = {".mcap": "mcap", ".db3": "sqlite3"}.get(path.suffix, "?")
    return f"ROS 2 {kind}"


@contextmanager
def _reading(path: str | Path) -> Iterator[Any]:
    """An open rosbags AnyReader on ``path``; rosbags' errors, while open, become one-line errors."""
    path = Path(path)
    rosbags = _rosbags()
    if not path.exists():
        raise UserError(f"bag not found: {path}")
    try:
        reader = rosbags.highlevel.AnyReader([path], default_typestore=typestore(ros2=True))
        reader.open()
    except (FileNotFoundError, rosbags.rosbag2.ReaderError) as exc:
        raise UserError(f"{path}: not a ROS bag (a ROS 1 .bag file, or a ROS 2 bag directory or its .db3 or "
                        f".mcap file): {exc}") from None
    except Exception as exc:  # rosbags and its storage libraries raise many kinds on a damaged file
        raise MeasurementError(f"{path}: truncated or corrupt bag: {exc}") from None
    try:
        yield reader
    except (UserError, MeasurementError, ConfigError):
        raise
    except Exception as exc:
        raise MeasurementError(f"{path}: truncated or corrupt bag: {exc}") from None
    finally:
        reader.close()


def _topics_text(topics: Mapping[str, Any]) -> str:
    return ", ".join(f"{name} ({info.msgtype})" for name, info in topics.items()) or "none"


def _rows(reader: Any) -> list[tuple[str, str, int]]:
    return [(name, str(info.msgtype), int(info.msgcount)) for name, info in sorted(reader.topics.items())]


def list_topics(path: str | Path) -> list[tuple[str, str, int]]:
    """``(topic, message type, message count)`` of every topic in the bag at ``path``, sorted by topic."""
    with _reading(path) as reader:
        return _rows(reader)


def describe(path: str | Path) -> str:
    """A table of the bag's topics, types and message counts, under a line naming its format and span."""
    path = Path(path)
    with _reading(path) as reader:
        rows = _rows(reader)
        span = reader.duration * 1e-9 if reader.message_count else 0.0
    width = max([len("topic")] + [len(r[0]) for r in rows])
    twidth = max([len("type")] + [len(r[1]) for r in rows])
    lines = [f"{path}: {_storage_name(path)} bag, {span:.3f} s, {len(rows)} topics",
             f"{'topic':<{width}}  {'type':<{twidth}}  messages"]
    lines += [f"{topic:<{width}}  {msgtype:<{twidth}}  {count:>8}" for topic, msgtype, count in rows]
    return "\n".join(lines)


def _topic(reader: Any, path: Path, topic: str, kinds: Sequence[str], option: str) -> str:
    """The message type of ``topic``, which must exist and be one of ``kinds``."""
    topics = reader.topics
    if topic not in topics:
        raise UserError(f"no topic {topic} in {path} (set {option}); its topics: {_topics_text(topics)}")
    msgtype = topics[topic].msgtype
    if msgtype not in kinds:
        raise MeasurementError(f"topic {topic} has the message type {msgtype}, which {option} cannot read; "
                               f"expected {' or '.join(kinds)}")
    return str(msgtype)


def _info_topic(reader: Any, path: Path, audio_topic: str) -> str:
    found = [name for name, info in reader.topics.items() if info.msgtype == AUDIO_INFO]
    if len(found) != 1:
        what = f"{len(found)} of them ({', '.join(found)})" if found else "none"
        raise UserError(f"{path}: the sample rate and format of {audio_topic} come from an {AUDIO_INFO} topic; "
                        f"the bag has {what}: name it with --audio-info-topic")
    return found[0]


def _deserializer(reader: Any, path: Path, msgtype: str) -> Callable[[bytes], Any]:
    """Deserialise ``msgtype`` with the bag's own definition, else the one :func:`typestore` knows."""
    if msgtype in reader.typestore.fielddefs:
        return lambda raw: reader.deserialize(raw, msgtype)
    ours = typestore(ros2=reader.is2)
    if msgtype not in ours.fielddefs:
        raise MeasurementError(f"{path}: the bag holds no definition of the message type {msgtype}")
    return (lambda raw: ours.deserialize_cdr(raw, msgtype)) if reader.is2 else \
        (lambda raw: ours.deserialize_ros1(raw, msgtype))


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@dataclass(frozen=True)
class _Format:
    channels: int
    fs: int
    dtype: np.dtype
    scale: int | None
    sample_format: str


def _audio_format(infos: list[tuple[int, Any]], topic: str) -> _Format:
    if not infos:
        raise MeasurementError(f"{topic} holds no messages: the audio's sample rate and format are unknown")
    first = infos[0][1]
    for t, info in infos[1:]:
        if int(info.sample_rate) != int(first.sample_rate):
            raise MeasurementError(f"{topic}: the sample rate changes mid-bag, from {int(first.sample_rate)} Hz "
                                   f"to {int(info.sample_rate)} Hz at t={t * 1e-9:.3f} s; split the bag there")
        for field in ("channels", "sample_format", "coding_format"):
            if getattr(info, field) != getattr(first, field):
                raise MeasurementError(f"{topic}: the audio's {field} changes mid-bag, from "
                                       f"{getattr(first, field)!r} to {getattr(info, field)!r} at "
                                       f"t={t * 1e-9:.3f} s; split the bag there")
    coding = str(first.coding_format).lower()
    if coding not in CODING_FORMATS:
        raise MeasurementError(f"{topic}: coding format {first.coding_format!r} is compressed; localize reads "
                               f"uncompressed audio (coding format wave)")
    fmt = str(first.sample_format).upper()
    if fmt not in SAMPLE_FORMATS:
        raise MeasurementError(f"{topic}: sample format {first.sample_format!r} is not one of "
                               f"{', '.join(SAMPLE_FORMATS)}")
    if int(first.sample_rate) <= 0 or int(first.channels) <= 0:
        raise MeasurementError(f"{topic}: the audio has {int(first.channels)} channels at "
                               f"{int(first.sample_rate)} Hz; both must be > 0")
    dtype, scale = SAMPLE_FORMATS[fmt]
    return _Format(int(first.channels), int(first.sample_rate), np.dtype(dtype), scale, fmt)


def _decode(chunks: list[np.ndarray], fmt: _Format, channel: int, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """``(samples of the channel (N,), frames per chunk)``."""
    if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel < fmt.channels:
        raise ConfigError(f"audio channel {channel!r} does not exist in {topic}: it has {fmt.channels} "
                          f"channel{'s' if fmt.channels != 1 else ''} (0..{fmt.channels - 1})")
    frame = fmt.channels * fmt.dtype.itemsize
    for i, data in enumerate(chunks):
        if len(data) % frame:
            raise MeasurementError(f"{topic}: message {i} has {len(data)} bytes, not a whole number of "
                                   f"{frame}-byte frames ({fmt.channels} channels of {fmt.sample_format})")
    frames = np.array([len(d) // frame for d in chunks], dtype=np.int64)
    raw = np.frombuffer(b"".join(d.tobytes() for d in chunks), dtype=fmt.dtype).reshape(-1, fmt.channels)
    samples = raw[:, channel].astype(np.float64)
    if fmt.dtype.kind == "u":
        samples = (samples - fmt.scale) / fmt.scale
    elif fmt.scale is not None:
        samples = samples / fmt.scale
    if not np.all(np.isfinite(samples)):
        bad = int(np.argmax(~np.isfinite(samples)))
        raise MeasurementError(f"{topic}: the audio has a non-finite sample (frame {bad})")
    return samples, frames


def gap_tolerance(frames: np.ndarray, fs: int) -> float:
    """The least excess (s) of a chunk's time step over its frame count that makes a gap: half the median
    chunk's duration, at least :data:`MIN_GAP`."""
    return max(0.5 * float(np.median(frames)) / fs, MIN_GAP)


def _lower_hull_slopes(x: np.ndarray, y: np.ndarray) -> list[float]:
    """Slopes of the edges of the lower convex hull of points with increasing ``x``."""
    hull: list[int] = []
    for i in range(len(x)):
        while len(hull) >= 2:
            o, a = hull[-2], hull[-1]
            if (x[a] - x[o]) * (y[i] - y[o]) - (y[a] - y[o]) * (x[i] - x[o]) <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    return [float((y[j] - y[i]) / (x[j] - x[i])) for i, j in zip(hull, hull[1:])]


def fit_clock(ref: np.ndarray, times: np.ndarray, firsts: Sequence[int], fs: int) -> tuple[float, np.ndarray]:
    """The lower-envelope clock line of chunks in pieces: ``(a, b)``, ``times[i] ~ b[p] + a ref[i]``.

    ``ref`` (frame indices, increasing) and ``times`` (s) are per chunk; piece ``p`` is the chunks
    ``firsts[p]..firsts[p + 1] - 1``. ``a`` (s per frame, shared) and ``b`` (s, one per piece) minimise
    ``sum(times - b[p] - a ref)`` subject to every residual being >= 0. For a given ``a`` the best
    ``b[p]`` is the piece's least ``times - a ref``, so the objective is convex and piecewise linear in
    ``a``, with its breakpoints at the slopes of the pieces' lower hulls: the best of those is the exact
    optimum. With no piece of two chunks the slope is ``1 / fs``.
    """
    ref = np.asarray(ref, dtype=float)
    times = np.asarray(times, dtype=float)
    bounds = list(firsts) + [len(ref)]
    candidates = [s for lo, hi in zip(bounds, bounds[1:]) for s in _lower_hull_slopes(ref[lo:hi], times[lo:hi])]
    counts = np.diff(bounds)
    starts = np.asarray(firsts)

    def offsets(a: float) -> np.ndarray:
        return np.minimum.reduceat(times - a * ref, starts)

    def cost(a: float) -> float:
        return float(np.sum(times - a * ref) - np.dot(counts, offsets(a)))

    nominal = 1.0 / fs
    a = min(candidates, key=lambda s: (cost(s), abs(s - nominal))) if candidates else nominal
    return a, offsets(a)


@dataclass(frozen=True)
class _Clock:
    """Bag time (ns) -> pipeline time (s): ``t0 + (tau - t0) rate / fs``, with ``t0 = ns0 * 1e-9 + s0``."""

    ns0: int  # the first chunk's time, ns
    s0: float  # the first frame's bag time after ns0, s
    rate: float
    fs: int

    @property
    def t0(self) -> float:
        return self.ns0 * 1e-9 + self.s0

    def pipeline(self, ns: np.ndarray) -> np.ndarray:
        rel = (np.asarray(ns, dtype=np.int64) - self.ns0).astype(np.float64) * 1e-9
        return self.t0 + (rel - self.s0) * (self.rate / self.fs)


def _place_audio(times_ns: np.ndarray, frames: np.ndarray, stamped: bool, fs: int, topic: str,
                 ) -> tuple[_Clock, list[tuple[int, float]]]:
    """The clock and the pieces ``(first frame, start time on the pipeline's clock)``: see the module
    docstring."""
    firsts_n = np.concatenate([[0], np.cumsum(frames)[:-1]])
    ref = firsts_n if stamped else firsts_n + frames
    rel = (times_ns - times_ns[0]).astype(np.float64) * 1e-9  # exact to the ns for 104 days
    excess = np.diff(rel) - np.diff(ref) / fs
    breaks = [0] + [i + 1 for i in np.flatnonzero(excess > gap_tolerance(frames, fs))]
    while True:
        a, b = fit_clock(ref, rel, breaks, fs)
        starts = b + a * firsts_n[breaks]  # each piece's first frame, s after times_ns[0]
        ends = starts[:-1] + a * np.diff(firsts_n[breaks])
        merged = [c for k, c in enumerate(breaks) if k == 0 or starts[k] > ends[k - 1]]
        if merged == breaks:
            break
        breaks = merged  # no room for a gap there: jitter, one piece
    rate = 1.0 / a
    if abs(rate / fs - 1.0) > MAX_RATE_ERROR:
        raise MeasurementError(f"{topic}: the audio's time stamps advance at {rate:.1f} samples/s, not the "
                               f"{fs} Hz its AudioInfo states")
    clock = _Clock(int(times_ns[0]), float(starts[0]), rate, fs)
    pieces = [(int(firsts_n[c]), clock.t0 + float(s - starts[0]) * (rate / fs)) for c, s in zip(breaks, starts)]
    return clock, pieces


def _planar(position: Any, orientation: Any, topic: str, t_ns: int) -> tuple[float, float, float]:
    q = np.array([orientation.x, orientation.y, orientation.z, orientation.w], dtype=float)
    norm = float(np.linalg.norm(q))
    if not norm > 1e-9:
        raise MeasurementError(f"{topic}: the pose at t={t_ns * 1e-9:.6f} s has a zero quaternion")
    return float(position.x), float(position.y), yaw_from_quaternion(*(q / norm))


def _pose_rows(msg: Any, msgtype: str, topic: str, frames: tuple[str, str] | None,
               seen: set[tuple[str, str]]) -> list[tuple[int, str, tuple[float, float, float]]]:
    """``(stamp ns, frame, (x, y, theta))`` of the poses in one message."""
    if msgtype == TF_MESSAGE:
        out = []
        for tr in msg.transforms:
            pair = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
            seen.add(pair)
            if pair == frames:
                t = _stamp_ns(tr.header.stamp)
                out.append((t, pair[0], _planar(tr.transform.translation, tr.transform.rotation, topic, t)))
        return out
    pose = msg.pose.pose if msgtype in (ODOMETRY, POSE_COV_STAMPED) else msg.pose
    t = _stamp_ns(msg.header.stamp)
    return [(t, msg.header.frame_id.lstrip("/"), _planar(pose.position, pose.orientation, topic, t))]


def read_bag(path: str | Path, audio_topic: str = "/audio", pose_topic: str = "/odom", channel: int = 0,
             info_topic: str | None = None, tf_frames: tuple[str, str] | None = None) -> BagRecording:
    """Read a recording from a ROS bag: the audio on ``audio_topic`` (channel ``channel``), its format from
    ``info_topic`` (None: the bag's only AudioInfo topic) and the poses on ``pose_topic`` (a TFMessage
    topic needs ``tf_frames``, the parent and child frame ids). See the module docstring for the clock,
    the gaps and the errors.
    """
    path = Path(path)
    with _reading(path) as reader:
        audio_type = _topic(reader, path, audio_topic, AUDIO_TYPES, "--audio-topic")
        info_topic = info_topic or _info_topic(reader, path, audio_topic)
        _topic(reader, path, info_topic, (AUDIO_INFO,), "--audio-info-topic")
        pose_type = _topic(reader, path, pose_topic, POSE_TYPES, "--pose-topic")
        if pose_type == TF_MESSAGE and tf_frames is None:
            raise UserError(f"{pose_topic} holds transforms ({TF_MESSAGE}): name the pose's parent and child "
                            f"frames with --tf-frames PARENT CHILD")
        frames = None if tf_frames is None else (tf_frames[0].lstrip("/"), tf_frames[1].lstrip("/"))
        wanted = [c for c in reader.connections if c.topic in (audio_topic, info_topic, pose_topic)]
        chunks: list[np.ndarray] = []
        times: list[int] = []
        stamps: list[int] = []
        infos: list[tuple[int, Any]] = []
        poses: list[tuple[int, str, tuple[float, float, float]]] = []
        seen: set[tuple[str, str]] = set()
        deserialize = {c.msgtype: _deserializer(reader, path, c.msgtype) for c in wanted}
        for connection, t_ns, raw in reader.messages(connections=wanted):
            msg = deserialize[connection.msgtype](raw)
            try:
                if connection.topic == audio_topic:
                    data = msg.audio.data if audio_type == AUDIO_DATA_STAMPED else msg.data
                    if len(data):
                        chunks.append(np.asarray(data, dtype=np.uint8))
                        times.append(int(t_ns))
                        stamps.append(_stamp_ns(msg.header.stamp) if audio_type == AUDIO_DATA_STAMPED else 0)
                elif connection.topic == info_topic:
                    infos.append((int(t_ns), SimpleNamespace(**{f: getattr(msg, f) for f in INFO_FIELDS})))
                else:
                    poses.extend(_pose_rows(msg, pose_type, pose_topic, frames, seen))
            except AttributeError as exc:
                raise MeasurementError(f"{connection.topic}: its {connection.msgtype} messages have no field "
                                       f"{exc.name!r} (the bag defines the type differently)") from None
    fmt = _audio_format(infos, info_topic)
    samples, frame_counts = _decode(chunks, fmt, channel, audio_topic)
    if not len(samples):
        raise MeasurementError(f"{audio_topic} holds no audio samples")
    stamped = audio_type == AUDIO_DATA_STAMPED and any(stamps)
    chunk_ns = np.array(stamps if stamped else times, dtype=np.int64)
    if stamped and np.any(np.diff(chunk_ns) < 0):
        i = int(np.argmax(np.diff(chunk_ns) < 0)) + 1
        raise MeasurementError(f"{audio_topic}: message {i} is stamped {chunk_ns[i] * 1e-9:.6f} s, before "
                               f"message {i - 1} ({chunk_ns[i - 1] * 1e-9:.6f} s)")
    clock, pieces = _place_audio(chunk_ns, frame_counts, stamped, fmt.fs, audio_topic)
    if not poses:
        if pose_type == TF_MESSAGE:
            pairs = ", ".join(f"{p} -> {c}" for p, c in sorted(seen)) or "none"
            raise MeasurementError(f"no transform {frames[0]} -> {frames[1]} on {pose_topic}; its transforms: "
                                   f"{pairs}")
        raise MeasurementError(f"{pose_topic} holds no poses")
    poses.sort(key=lambda row: row[0])
    keep = [row for i, row in enumerate(poses) if i == 0 or row[0] != poses[i - 1][0]]  # a pose sent twice
    trajectory = Trajectory(clock.pipeline(np.array([row[0] for row in keep], dtype=np.int64)),
                            np.array([row[2] for row in keep], dtype=float))
    gaps = AudioGaps(tuple((s0 + (i1 - i0) / fmt.fs, s1) for (i0, s0), (i1, s1) in zip(pieces, pieces[1:])))
    return BagRecording(path, _storage_name(path), samples, fmt.fs, clock.t0, tuple(pieces), trajectory, gaps,
                        keep[0][1], clock.rate, audio_topic, info_topic, pose_topic)


def check_coverage(recording: BagRecording, window: float) -> None:
    """UserError unless some segment of ``window`` s has a pose at its centre."""
    times = recording.trajectory.times
    start, end = recording.start_time, recording.end_time
    if times[-1] < start + window / 2 or times[0] > end - window / 2:
        raise UserError(f"the poses on {recording.pose_topic} ({times[0]:.3f}..{times[-1]:.3f} s) do not cover "
                        f"the audio on {recording.audio_topic} ({start:.3f}..{end:.3f} s)")


def gap_line(recording: BagRecording, window: float, hop: float) -> str:
    """One line on the gaps in the audio: how many, how long, and the segments they cost."""
    gaps = recording.gaps
    skipped = gaps.affected_segments(recording.start_time, recording.end_time, window, hop)
    return (f"{gaps.count} gap{'s' if gaps.count != 1 else ''} in the audio on {recording.audio_topic} "
            f"({gaps.missing_seconds:.3f} s missing, the first at t={gaps.intervals[0][0]:.3f} s): "
            f"{skipped} segment{'s' if skipped != 1 else ''} spanning them skipped, none zero-filled")


def summary(recording: BagRecording, window: float, hop: float) -> dict[str, Any]:
    """What results.json records of a bag input: its topics, frame, clock and gaps."""
    gaps = recording.gaps
    return {"path": str(recording.path), "storage": recording.storage, "audio_topic": recording.audio_topic,
            "audio_info_topic": recording.info_topic, "pose_topic": recording.pose_topic,
            "frame_id": recording.frame_id, "poses": len(recording.trajectory), "start_time": recording.start_time,
            "rate_on_bag_clock_hz": recording.rate,
            "audio_gaps": {"count": gaps.count, "missing_s": gaps.missing_seconds,
                           "skipped_segments": gaps.affected_segments(recording.start_time, recording.end_time,
                                                                      window, hop),
                           "intervals": [list(interval) for interval in gaps.intervals]}}


# ----------------------------------------------------------------------------------------- writing
def check_topic_name(topic: str, option: str = "--estimate-topic") -> str:
    """``topic`` if it is a ROS topic name (``/a/b``, each name a letter or ``_`` then letters, digits, ``_``)."""
    if not isinstance(topic, str) or not _TOPIC_NAME.match(topic):
        raise UserError(f"{option} must be a ROS topic name such as /mono_ssl/source, got {topic!r}")
    return topic


def check_estimates_bag(path: Path, topic: str) -> None:
    """UserError unless a new estimates bag can be written at ``path`` on topics under ``topic``."""
    check_topic_name(topic)
    if path.exists():
        raise UserError(f"the estimates bag exists already, not overwriting: {path}")
    if not path.parent.is_dir():
        raise UserError(f"the estimates bag's folder does not exist: {path.parent}")


def estimate_topics(topic: str, labels: Sequence[str]) -> dict[str, tuple[str, str]]:
    """Backend label -> ``(PointStamped topic, PoseWithCovarianceStamped topic)``: ``{topic}/{label}`` and
    ``{topic}/{label}/covariance``, the label's characters other than letters, digits and ``_`` made ``_``."""
    out: dict[str, tuple[str, str]] = {}
    for label in labels:
        name = re.sub(r"[^A-Za-z0-9_]", "_", str(label))
        name = name if re.match(r"[A-Za-z_]", name) else f"_{name}"
        point = f"{topic.rstrip('/')}/{name}"
        if any(point == p for p, _ in out.values()):
            raise UserError(f"backends {label!r} and another one would write the same topic {point}; rename one")
        out[str(label)] = (point, f"{point}/covariance")
    return out


def _open_writer(path: Path, storage: str) -> tuple[Any, Any, Callable[[Any, str], Any]]:
    """``(writer, typestore, serialise)`` of a new bag at ``path``: ROS 1 for a ``.bag``, else ROS 2."""
    rosbags = _rosbags()
    if path.suffix == ".bag":
        store = typestore(ros2=False)
        return rosbags.rosbag1.Writer(path), store, store.serialize_ros1
    store = typestore(ros2=True)
    plugin = {"mcap": rosbags.rosbag2.StoragePlugin.MCAP, "sqlite3": rosbags.rosbag2.StoragePlugin.SQLITE3}[storage]
    return rosbags.rosbag2.Writer(path, version=9, storage_plugin=plugin), store, store.serialize_cdr


def header(store: Any, stamp_ns: int, frame_id: str) -> Any:
    """A std_msgs/msg/Header of ``store`` (ROS 1's has a ``seq``, set to 0)."""
    types = store.types
    time = types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    extra = {"seq": 0} if "seq" in types["std_msgs/msg/Header"].__dataclass_fields__ else {}
    return types["std_msgs/msg/Header"](stamp=time, frame_id=frame_id, **extra)


def write_estimates_bag(path: str | Path, estimates: Mapping[str, tuple[Any, Any, Any]], topic: str,
                        frame_id: str, bag_time: Callable[[float], float] = float,
                        storage: str = "mcap") -> dict[str, tuple[str, str]]:
    """Write a new bag of the estimates: a ROS 1 bag when ``path`` ends in ``.bag``, else a ROS 2 bag
    directory in ``storage`` (``mcap`` or ``sqlite3``).

    ``estimates`` maps a backend label to ``(times (N,), positions (N, 2), covariances (N, 2, 2))``, one
    row per update; each becomes a ``geometry_msgs/msg/PointStamped`` (z = 0) on ``{topic}/{label}`` and a
    ``geometry_msgs/msg/PoseWithCovarianceStamped`` on ``{topic}/{label}/covariance`` (identity
    orientation; the 6 x 6 covariance holds the 2 x 2 position covariance in its x, y block, zeros
    elsewhere), stamped (header and bag time) ``bag_time(time)`` in frame ``frame_id``. Returns the topics
    per label.
    """
    path = Path(path)
    check_estimates_bag(path, topic)
    topics = estimate_topics(topic, list(estimates))
    writer, store, serialise = _open_writer(path, storage)
    types = store.types
    geometry = {name: types[f"geometry_msgs/msg/{name}"]
                for name in ("Point", "Quaternion", "Pose", "PoseWithCovariance", "PointStamped",
                             "PoseWithCovarianceStamped")}
    with writer:
        for label, (times, positions, covariances) in estimates.items():
            point_topic, cov_topic = topics[label]
            points = writer.add_connection(point_topic, POINT_STAMPED, typestore=store)
            poses = writer.add_connection(cov_topic, POSE_COV_STAMPED, typestore=store)
            for t, p, c in zip(np.asarray(times, dtype=float), np.asarray(positions, dtype=float),
                               np.asarray(covariances, dtype=float)):
                stamp = int(round(float(bag_time(float(t))) * 1e9))
                head = header(store, stamp, frame_id)
                point = geometry["Point"](x=float(p[0]), y=float(p[1]), z=0.0)
                cov6 = np.zeros((6, 6))
                cov6[:2, :2] = c
                pose = geometry["Pose"](position=point, orientation=geometry["Quaternion"](x=0.0, y=0.0, z=0.0,
                                                                                          w=1.0))
                writer.write(points, stamp, serialise(geometry["PointStamped"](header=head, point=point),
                                                      POINT_STAMPED))
                msg = geometry["PoseWithCovarianceStamped"](
                    header=head, pose=geometry["PoseWithCovariance"](pose=pose, covariance=cov6.reshape(36)))
                writer.write(poses, stamp, serialise(msg, POSE_COV_STAMPED))
    return topics
