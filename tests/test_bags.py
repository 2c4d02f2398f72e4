"""ROS bags in (``mono-ssl localize --bag``) and out (``--write-bag``): the same estimates as from WAV + CSV,
the audio clock (jitter, drift, gaps), and one-line errors for bad bags."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("rosbags")

from frontends.oracle import OracleFrontend  # noqa: E402
from mono_ssl import UserError, bags, build_backend  # noqa: E402
from mono_ssl.cli import main  # noqa: E402
from mono_ssl.io import read_poses, read_wav, write_poses_csv  # noqa: E402
from mono_ssl.pipeline import localize_recording  # noqa: E402
from mono_ssl.trajectories import circle  # noqa: E402

FS = 16000  # 62 500 ns a sample: chunk times are whole nanoseconds
CHUNK = 1600  # frames per message (0.1 s)
T0_NS = 100 * 10**9  # the first sample's time on the bag's clock
SOURCE = (2.0, 2.5)
WINDOW, HOP = 0.2, 0.1
CONFIG = """\
audio: {channel: 1, start_time: 100.0}
microphone: {offset: [0.0, 0.0]}
pipeline: {window: 0.2, hop: 0.1, chunk: null}
frontend: {type: oracle, source: [2.0, 2.5], noise_std: 0.05, seed: 0}
backends: {ekf: ekf, isam2-scale: {type: isam2, calibration: scale}}
truth: [2.0, 2.5]
scoring: {radius: 0.5}
"""


@pytest.fixture(scope="module")
def sim():
    """Half a lap of a 1 m circle at 0.4 m/s (7.9 s): two channels of 16-bit audio (0 silent, 1 noise; 79
    messages) and 80 poses at 10 Hz, stamped on whole nanoseconds from 100 s."""
    traj = circle(speed=0.4, laps=0.5)
    n = int(round(traj.duration * FS))
    ints = np.zeros((n, 2), dtype=np.int16)
    ints[:, 1] = np.random.default_rng(0).integers(-3000, 3000, n)
    pose_ns = T0_NS + np.round(traj.times * 1e9).astype(np.int64)
    return SimpleNamespace(ints=ints, pose_ns=pose_ns, poses=traj.poses)


def _storage(path: Path) -> str:
    return "mcap" if path.name.endswith("mcap") else "sqlite3"


def _writer(path: Path):
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    if path.suffix == ".bag":
        store = bags.typestore(ros2=False)
        return Writer1(path), store, store.serialize_ros1
    store = bags.typestore(ros2=True)
    plugin = StoragePlugin.MCAP if _storage(path) == "mcap" else StoragePlugin.SQLITE3
    return Writer2(path, version=9, storage_plugin=plugin), store, store.serialize_cdr


def _pose_msg(store, kind: str, ns: int, pose) -> tuple[str, object]:
    t = store.types
    x, y, th = pose
    head = bags.header(store, int(ns), "map")
    position = t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.3)
    orientation = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(th / 2)), w=float(np.cos(th / 2)))
    pose_msg = t["geometry_msgs/msg/Pose"](position=position, orientation=orientation)
    with_cov = t["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg, covariance=np.zeros(36))
    if kind == "odom":
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                               angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        return bags.ODOMETRY, t[bags.ODOMETRY](header=head, child_frame_id="base_link", pose=with_cov, twist=twist)
    if kind == "pose":
        return bags.POSE_STAMPED, t[bags.POSE_STAMPED](header=head, pose=pose_msg)
    if kind == "posecov":
        return bags.POSE_COV_STAMPED, t[bags.POSE_COV_STAMPED](header=head, pose=with_cov)
    vec = t["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=0.3)
    transform = t["geometry_msgs/msg/Transform"](translation=vec, rotation=orientation)
    other = t["geometry_msgs/msg/Transform"](translation=t["geometry_msgs/msg/Vector3"](x=9.0, y=9.0, z=0.0),
                                             rotation=orientation)
    ts = t["geometry_msgs/msg/TransformStamped"]
    return bags.TF_MESSAGE, t[bags.TF_MESSAGE](transforms=[
        ts(header=bags.header(store, int(ns), "odom"), child_frame_id="base_link", transform=other),
        ts(header=head, child_frame_id="base_link", transform=transform)])


def write_bag(path: Path, sim, fmt: str = "S16LE", stamped: bool = False, poses: str = "odom",
              receive_ns=None, pose_ns=None, drop=(), rates=(FS,)) -> Path:
    """A bag of ``sim``: AudioInfo on /audio_info (one message per rate in ``rates``), the audio on /audio
    in 0.1 s messages (``drop``: indices of messages left out), poses on /odom (``poses``: odom, pose,
    posecov; or tf, on /tf). Unstamped chunks are received at ``receive_ns(first, last frame)`` (default:
    the time just after the last frame), stamped ones stamped with their first frame's time."""
    writer, store, serialise = _writer(path)
    types = store.types
    samples = sim.ints if fmt == "S16LE" else (sim.ints / 32768.0).astype("<f4")
    audio_type = bags.AUDIO_DATA_STAMPED if stamped else bags.AUDIO_DATA
    with writer:
        info = writer.add_connection("/audio_info", bags.AUDIO_INFO, typestore=store)
        audio = writer.add_connection("/audio", audio_type, typestore=store)
        pose_type = _pose_msg(store, poses, 0, (0.0, 0.0, 0.0))[0]
        pose_con = writer.add_connection("/tf" if poses == "tf" else "/odom", pose_type, typestore=store)
        for k, rate in enumerate(rates):
            msg = types[bags.AUDIO_INFO](channels=2, sample_rate=rate, sample_format=fmt, bitrate=0,
                                         coding_format="wave")
            writer.write(info, T0_NS - 10**6 + k * 4 * 10**9, serialise(msg, bags.AUDIO_INFO))
        for i, first in enumerate(range(0, len(samples), CHUNK)):
            if i in drop:
                continue
            block = samples[first:first + CHUNK]
            data = types[bags.AUDIO_DATA](data=np.frombuffer(block.tobytes(), dtype=np.uint8))
            last = first + len(block)
            if stamped:
                stamp = T0_NS + first * 62_500
                msg = types[audio_type](header=bags.header(store, stamp, "mic"), audio=data)
                t_ns = stamp + 7_000_000 + i * 1000  # received late, by a varying delay
            else:
                msg = data
                t_ns = receive_ns(first, last) if receive_ns else T0_NS + last * 62_500
            writer.write(audio, int(t_ns), serialise(msg, audio_type))
        for ns, pose in zip(sim.pose_ns if pose_ns is None else pose_ns, sim.poses):
            msgtype, msg = _pose_msg(store, poses, ns, pose)
            writer.write(pose_con, int(ns), serialise(msg, msgtype))
    return path


def wav_and_csv(tmp: Path, sim, fmt: str = "S16LE", pose_times=None) -> tuple[Path, Path]:
    """The same recording as a WAV (16-bit or float) and a poses CSV."""
    import soundfile as sf

    wav = tmp / f"rec_{fmt}.wav"
    if fmt == "S16LE":
        sf.write(wav, sim.ints, FS, subtype="PCM_16")
    else:
        sf.write(wav, (sim.ints / 32768.0).astype(np.float32), FS, subtype="FLOAT")
    csv = tmp / "poses.csv"
    write_poses_csv(csv, sim.pose_ns * 1e-9 if pose_times is None else pose_times, sim.poses)
    return wav, csv


def localize(audio, fs, times, poses, start_time, pieces=None):
    """Oracle ranges (seeded) into an EKF and an iSAM2 with a range scale."""
    backends = {"ekf": build_backend({"type": "ekf"}),
                "isam2": build_backend({"type": "isam2", "calibration": "scale"})}
    return localize_recording(OracleFrontend(source=SOURCE, noise_std=0.05, seed=0), backends, audio, fs, times, poses,
                              window=WINDOW, hop=HOP, start_time=start_time, pieces=pieces)


def from_bag(path: Path, **kw):
    rec = bags.read_bag(path, channel=1, **kw)
    return rec, localize(rec.audio, rec.fs, rec.trajectory.times, rec.trajectory.poses, rec.start_time,
                         rec.pieces)


def from_files(wav: Path, csv: Path, start_time: float = 100.0):
    audio, fs = read_wav(wav, channel=1)
    traj = read_poses(csv)
    return localize(audio, fs, traj.times, traj.poses, start_time)


def assert_same_estimates(a, b, tol: float = 1e-9) -> None:
    assert list(a.traces) == list(b.traces)
    for name in a.traces:
        ta, pa, ca = a.traces[name].arrays()
        tb, pb, cb = b.traces[name].arrays()
        assert len(ta) == len(tb) > 70, name
        np.testing.assert_allclose(ta, tb, rtol=0, atol=tol)
        np.testing.assert_allclose(pa, pb, rtol=0, atol=tol)
        np.testing.assert_allclose(ca, cb, rtol=0, atol=tol)


# ------------------------------------------------------------------------------ same as WAV + CSV
@pytest.mark.parametrize(
    ("name", "fmt", "stamped", "poses"),
    [("rec.bag", "S16LE", False, "odom"), ("rec_db3", "F32LE", True, "pose"), ("rec_mcap", "S16LE", False, "tf"),
     ("rec.bag", "F32LE", True, "posecov")],
)
def test_a_bag_gives_the_estimates_of_the_wav_and_csv(tmp_path, sim, name, fmt, stamped, poses):
    path = write_bag(tmp_path / name, sim, fmt=fmt, stamped=stamped, poses=poses)
    rec, result = from_bag(path, pose_topic="/tf" if poses == "tf" else "/odom",
                           tf_frames=("map", "base_link") if poses == "tf" else None)
    assert rec.storage == {"rec.bag": "ROS 1", "rec_db3": "ROS 2 sqlite3", "rec_mcap": "ROS 2 mcap"}[name]
    assert rec.fs == FS and len(rec.audio) == len(sim.ints) and rec.pieces == ((0, rec.start_time),)
    assert rec.start_time == pytest.approx(100.0, abs=1e-12) and rec.rate == pytest.approx(FS, rel=1e-12)
    assert rec.frame_id == "map" and rec.gaps.count == 0
    assert_same_estimates(result, from_files(*wav_and_csv(tmp_path, sim, fmt)))


def test_receive_jitter_does_not_move_the_audio(tmp_path, sim):
    # Each chunk arrives 0..40 ms late, every seventh on time: the lower envelope is the capture clock.
    delay = np.random.default_rng(1).uniform(0.0, 0.04, len(sim.ints) // CHUNK + 1)
    delay[::7] = 0.0

    def receive(first, last):
        return T0_NS + last * 62_500 + int(delay[first // CHUNK] * 1e9)

    rec, result = from_bag(write_bag(tmp_path / "jitter.bag", sim, receive_ns=receive))
    assert rec.gaps.count == 0 and rec.start_time == pytest.approx(100.0, abs=1e-12)
    assert_same_estimates(result, from_files(*wav_and_csv(tmp_path, sim)))
    # a least-squares line through the receive times would put the audio 17 ms late on average
    assert np.mean(delay) > 0.015


def test_clock_drift_between_the_sample_count_and_the_bag_is_corrected(tmp_path, sim):
    # The sound card runs 200 ppm fast against the bag's clock: 16003.2 samples per bag second. Sample n
    # is captured at bag time 100 + n / 16003.2; a pose at sample-clock time t was stamped 100 + (t - 100) / k.
    k = 1 + 200e-6
    sample_clock = 100.0 + (sim.pose_ns - T0_NS) * 1e-9
    bag_pose_ns = T0_NS + np.round((sample_clock - 100.0) / k * 1e9).astype(np.int64)

    def receive(first, last):
        return T0_NS + int(round(last / (FS * k) * 1e9))

    rec, result = from_bag(write_bag(tmp_path / "drift_mcap", sim, receive_ns=receive, pose_ns=bag_pose_ns))
    assert rec.rate == pytest.approx(FS * k, rel=1e-9)
    np.testing.assert_allclose(rec.trajectory.times, sample_clock, rtol=0, atol=2e-9)
    assert rec.bag_time(rec.trajectory.times[-1]) == pytest.approx(bag_pose_ns[-1] * 1e-9, abs=2e-9)
    # over 7.9 s the drift is 1.6 ms; left uncorrected it moves the estimates by about 1e-4 m
    assert_same_estimates(result, from_files(*wav_and_csv(tmp_path, sim, pose_times=sample_clock)))


def test_gaps_split_the_audio_and_no_segment_spans_one(tmp_path, sim):
    rec, result = from_bag(write_bag(tmp_path / "gaps.bag", sim, drop=(20, 21, 22, 50)))
    assert rec.gaps.count == 2 and rec.gaps.missing_seconds == pytest.approx(0.4, abs=1e-9)
    assert [first for first, _ in rec.pieces] == [0, 20 * CHUNK, 47 * CHUNK]
    np.testing.assert_allclose([start for _, start in rec.pieces], [100.0, 102.3, 105.1], atol=1e-9)
    assert len(rec.audio) == len(sim.ints) - 4 * CHUNK
    np.testing.assert_array_equal(rec.audio[20 * CHUNK:20 * CHUNK + 10], sim.ints[23 * CHUNK:23 * CHUNK + 10, 1]
                                  / 32768.0)
    assert result.report.stats.audio_gaps == 2
    for m in result.measurements:  # a segment is centred on its time, WINDOW long
        for g0, g1 in rec.gaps.intervals:
            assert m.time + WINDOW / 2 <= g0 + 1e-9 or m.time - WINDOW / 2 >= g1 - 1e-9, (m.time, g0, g1)
    # segments starting at 101.9..102.2 s and 104.9..105.0 s would have spanned a gap
    assert rec.gaps.affected_segments(rec.start_time, rec.end_time, WINDOW, HOP) == 6
    uninterrupted = int((rec.end_time - rec.start_time - WINDOW) / HOP + 1e-9) + 1
    assert result.report.stats.segments == uninterrupted - 6


# -------------------------------------------------------------------------------------------- CLI
def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(capsys, *argv: str) -> str:
    code, _, err = run_cli(capsys, "localize", *argv)
    assert code == 1 and err.count("\n") == 1, err
    prefix = "mono-ssl localize: error: "
    assert err.startswith(prefix)
    return err[len(prefix):].rstrip("\n")


@pytest.fixture(scope="module")
def wav_run(tmp_path_factory, sim):
    """``localize --audio --poses`` on the recording: its results.json and estimates.csv."""
    tmp = tmp_path_factory.mktemp("wav")
    wav, csv = wav_and_csv(tmp, sim)
    (tmp / "loc.yaml").write_text(CONFIG)
    assert main(["localize", "--audio", str(wav), "--poses", str(csv), "--config", str(tmp / "loc.yaml"),
                 "--out", str(tmp / "out")]) == 0
    return json.loads((tmp / "out" / "results.json").read_text()), (tmp / "out" / "estimates.csv").read_text()


@pytest.mark.parametrize(("name", "out_name"), [("rec.bag", "est.bag"), ("rec_mcap", "est_bag")])
def test_localize_bag_matches_the_wav_run_and_writes_an_estimates_bag(capsys, tmp_path, sim, wav_run, name,
                                                                      out_name):
    from rosbags.highlevel import AnyReader

    bag = write_bag(tmp_path / name, sim)
    (tmp_path / "loc.yaml").write_text(CONFIG)
    out_bag = tmp_path / out_name
    code, stdout, err = run_cli(capsys, "localize", "--bag", str(bag), "--audio-topic", "/audio", "--pose-topic",
                                "/odom", "--config", str(tmp_path / "loc.yaml"), "--out", str(tmp_path / "out"),
                                "--write-bag", str(out_bag), "--estimate-topic", "/ssl")
    assert code == 0 and err == "", err
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    wav_results, wav_csv = wav_run
    for label, row in wav_results["backends"].items():
        np.testing.assert_allclose(results["backends"][label]["final_position"], row["final_position"], rtol=0,
                                   atol=1e-9)
        assert results["backends"][label]["updates"] == row["updates"] > 70
    assert (tmp_path / "out" / "estimates.csv").read_text() == wav_csv
    assert results["bag"]["audio_gaps"]["count"] == 0 and results["bag"]["frame_id"] == "map"
    assert (tmp_path / "out" / "trajectory.png").exists() and (tmp_path / "out" / "error_vs_time.png").exists()
    assert f"wrote {out_bag}: one point per update on /ssl/BACKEND" in stdout

    rows = [line.split(",") for line in wav_csv.splitlines()[1:]]
    with AnyReader([out_bag]) as reader:
        topics = {t: (info.msgtype, info.msgcount) for t, info in reader.topics.items()}
        assert topics == {
            "/ssl/ekf": (bags.POINT_STAMPED, wav_results["backends"]["ekf"]["updates"]),
            "/ssl/ekf/covariance": (bags.POSE_COV_STAMPED, wav_results["backends"]["ekf"]["updates"]),
            "/ssl/isam2_scale": (bags.POINT_STAMPED, wav_results["backends"]["isam2-scale"]["updates"]),
            "/ssl/isam2_scale/covariance": (bags.POSE_COV_STAMPED,
                                            wav_results["backends"]["isam2-scale"]["updates"]),
        }
        points = [c for c in reader.connections if c.topic == "/ssl/ekf"]
        ekf_rows = [r for r in rows if r[0] == "ekf"]
        got = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=points)]
        covs = [c for c in reader.connections if c.topic == "/ssl/ekf/covariance"]
        last_cov = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=covs)][-1]
    for (t_ns, msg), row in zip(got, ekf_rows):
        assert msg.header.frame_id == "map" and t_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert t_ns * 1e-9 == pytest.approx(float(row[1]), abs=1e-4)
        assert (msg.point.x, msg.point.y) == pytest.approx((float(row[2]), float(row[3])), abs=1e-5)
    cov = np.asarray(last_cov.pose.covariance).reshape(6, 6)
    assert cov[0, 0] == pytest.approx(float(ekf_rows[-1][4]), rel=1e-5) and not cov[2:].any()


def test_list_prints_topics_types_and_counts(capsys, tmp_path, sim):
    bag = write_bag(tmp_path / "rec.bag", sim, drop=range(10, 79))
    code, out, _ = run_cli(capsys, "localize", "--bag", str(bag), "--list")
    assert code == 0
    assert out.splitlines() == [
        f"{bag}: ROS 1 bag, 7.901 s, 3 topics",
        "topic        type                             messages",
        "/audio       audio_common_msgs/msg/AudioData        10",
        "/audio_info  audio_common_msgs/msg/AudioInfo         1",
        "/odom        nav_msgs/msg/Odometry                  80",
    ]


def test_gaps_are_reported_in_one_line_and_in_the_results(capsys, tmp_path, sim):
    bag = write_bag(tmp_path / "gaps_db3", sim, drop=(20, 21, 22, 50))
    (tmp_path / "loc.yaml").write_text(CONFIG)
    code, _, err = run_cli(capsys, "localize", "--bag", str(bag), "--config", str(tmp_path / "loc.yaml"), "--out",
                           str(tmp_path / "out"))
    assert code == 0
    assert err == ("mono-ssl localize: warning: 2 gaps in the audio on /audio (0.400 s missing, the first at "
                   "t=102.000 s): 6 segments spanning them skipped, none zero-filled\n")
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    gaps = results["bag"]["audio_gaps"]
    assert gaps["count"] == 2 and gaps["skipped_segments"] == 6
    np.testing.assert_allclose(gaps["intervals"], [[102.0, 102.3], [105.0, 105.1]], atol=1e-9)
    assert results["stream"]["audio_gaps"] == 2


# -------------------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def good_bag(tmp_path_factory, sim):
    return write_bag(tmp_path_factory.mktemp("bag") / "rec.bag", sim)


def test_a_missing_topic_lists_the_bags_topics(capsys, good_bag):
    assert one_line_error(capsys, "--bag", str(good_bag), "--audio-topic", "/mic") == (
        f"no topic /mic in {good_bag} (set --audio-topic); its topics: /audio (audio_common_msgs/msg/AudioData), "
        f"/audio_info (audio_common_msgs/msg/AudioInfo), /odom (nav_msgs/msg/Odometry)")


def test_an_unknown_message_type_is_named(capsys, good_bag):
    assert one_line_error(capsys, "--bag", str(good_bag), "--pose-topic", "/audio") == (
        "topic /audio has the message type audio_common_msgs/msg/AudioData, which --pose-topic cannot read; "
        "expected nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped or "
        "geometry_msgs/msg/PoseWithCovarianceStamped or tf2_msgs/msg/TFMessage")


def test_a_sample_rate_change_mid_bag(capsys, tmp_path, sim):
    bag = write_bag(tmp_path / "rates_mcap", sim, rates=(FS, 48000))
    assert one_line_error(capsys, "--bag", str(bag)) == (
        "/audio_info: the sample rate changes mid-bag, from 16000 Hz to 48000 Hz at t=103.999 s; split the bag "
        "there")


def test_poses_that_do_not_cover_the_audio(capsys, tmp_path, sim):
    bag = write_bag(tmp_path / "late.bag", sim, pose_ns=sim.pose_ns + 50 * 10**9)
    assert one_line_error(capsys, "--bag", str(bag)) == (
        "the poses on /odom (150.000..157.900 s) do not cover the audio on /audio (100.000..107.900 s)")


@pytest.mark.parametrize(("name", "reason"), [
    ("rec.bag", "Bag index looks damaged: ('Header could not be read from file.',)"),
    ("rec_mcap", "File end magic is invalid."),
])
def test_a_truncated_bag(capsys, tmp_path, sim, name, reason):
    bag = write_bag(tmp_path / name, sim)
    data_file = bag if bag.suffix == ".bag" else next(bag.glob("*.mcap"))
    data = data_file.read_bytes()
    data_file.write_bytes(data[:len(data) // 2])
    assert one_line_error(capsys, "--bag", str(bag)) == f"{bag}: truncated or corrupt bag: {reason}"


def test_a_tf_topic_needs_its_frames_and_names_the_ones_it_has(capsys, tmp_path, sim):
    bag = write_bag(tmp_path / "tf.bag", sim, poses="tf")
    assert one_line_error(capsys, "--bag", str(bag), "--pose-topic", "/tf") == (
        "/tf holds transforms (tf2_msgs/msg/TFMessage): name the pose's parent and child frames with "
        "--tf-frames PARENT CHILD")
    assert one_line_error(capsys, "--bag", str(bag), "--pose-topic", "/tf", "--tf-frames", "map", "base") == (
        "no transform map -> base on /tf; its transforms: map -> base_link, odom -> base_link")


def test_the_recording_is_given_one_way(capsys, tmp_path, good_bag):
    assert one_line_error(capsys) == "give the recording as --audio REC.wav --poses POSES.csv, or as --bag BAG"
    assert one_line_error(capsys, "--bag", str(good_bag), "--audio", "x.wav") == (
        "--bag holds the audio and the poses: drop --audio")
    assert one_line_error(capsys, "--audio", "x.wav", "--poses", "p.csv", "--write-bag", "o.bag") == (
        "--write-bag needs --bag BAG")
    assert one_line_error(capsys, "--bag", str(tmp_path / "nope.bag")) == f"bag not found: {tmp_path / 'nope.bag'}"
    assert one_line_error(capsys, "--bag", str(good_bag), "--write-bag", str(good_bag)) == (
        f"the estimates bag exists already, not overwriting: {good_bag}")
    assert one_line_error(capsys, "--bag", str(good_bag), "--write-bag", str(tmp_path / "o.bag"),
                          "--estimate-topic", "ssl") == (
        "--estimate-topic must be a ROS topic name such as /mono_ssl/source, got 'ssl'")


def test_without_rosbags_the_error_says_how_to_install_it(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    with pytest.raises(UserError) as info:
        bags.read_bag(tmp_path / "rec.bag")
    assert str(info.value) == 'reading ROS bags needs the rosbags package: pip install -e ".[ros]"'


def test_a_bag_copied_as_its_storage_file_reads_the_same(tmp_path, sim):
    bag = write_bag(tmp_path / "rec_mcap", sim)
    single = tmp_path / "single.mcap"
    shutil.copy(next(bag.glob("*.mcap")), single)
    a, b = bags.read_bag(bag, channel=1), bags.read_bag(single, channel=1)
    np.testing.assert_array_equal(a.audio, b.audio)
    np.testing.assert_array_equal(a.trajectory.times, b.trajectory.times)
