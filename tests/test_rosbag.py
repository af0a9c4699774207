"""ROS 2 bags of event_camera_msgs/EventPacket: the two shared samples pinned to event_camera_py's
checksums, synthetic bags for each encoding (libcaer roll-over, libcaer_cmp vectors, evt3 split
across messages), topic selection, damaged bags (one line, exit 1), and the flows bag `run` writes."""

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.errors import EvaedgeError
from evaedge.events import open_events, read_events
from evaedge.events.evt3 import Evt3State, decode_evt3
from evaedge.events.evt3_encoder import encode_evt3
from evaedge.events.rosbag import RosbagReader
from evaedge.io.flowbag import FLOW_TOPIC, WINDOW_START_TOPIC, write_event_bag
from evaedge.io.flowio import read_flow_file
from fixtures.real_data import REAL_DIR

runner = CliRunner()
DB3 = REAL_DIR / "ros2-evt3-db3"
MCAP = REAL_DIR / "ros2-davis346-mcap"
# event_camera_py tests/test_2.py: find_first_sensor_time of the first message
MCAP_FIRST_SENSOR_US = 1_744_227_144_732_712


def _shared(folder: Path) -> Path:
    if not folder.exists():
        pytest.skip(f"shared sample {folder} is absent (shared data not mounted; set EVAEDGE_REAL_DATA)")
    return folder


@pytest.fixture(scope="module")
def db3_bag():
    with RosbagReader(_shared(DB3)) as bag:
        yield bag, bag.read_all(), bag.read_triggers()


@pytest.fixture(scope="module")
def mcap_bag():
    with RosbagReader(_shared(MCAP)) as bag:
        yield bag, bag.read_all()


# -- the shared samples, against event_camera_py's own checks -------------------------------------

def test_evt3_db3_matches_event_camera_py_checksums(db3_bag):
    bag, ev, trig = db3_bag
    assert (bag.encoding, bag.topic, bag.width, bag.height) == ("evt3", "/event_camera/events", 640, 480)
    assert int((ev.p == 0).sum()) == 218_291 and int((ev.p == 1).sum()) == 125_183
    # test_1.py: sum of t over CD and trigger events, sensor time in µs (int32 CD t does not wrap)
    assert int(ev.t_us.sum()) + int(trig.t_us.sum()) == 2_885_601_049_874
    assert int(ev.t_us[0]) == 7_139_845  # test_1.py: "first sensor time in data set"
    # test_1.py checks the rising count twice and never the falling one: the stream has 2079
    # falling edges, and its time sum (above) only matches with all 4157 edges
    assert int((trig.edge == 0).sum()) == 2078 and int((trig.edge == 1).sum()) == 2079
    assert bag.num_triggers == 4157 and np.all(np.diff(trig.t_us) >= 0)


def test_mcap_with_empty_storage_identifier_matches_event_camera_py(mcap_bag):
    bag, ev = mcap_bag
    assert "storage_identifier: \"\"" in (MCAP / "metadata.yaml").read_text()
    assert (bag.encoding, bag.width, bag.height) == ("libcaer_cmp", 346, 260)
    assert int((ev.p == 0).sum()) == 360_223 and int((ev.p == 1).sum()) == 211_043
    assert int(ev.t_us[0]) == MCAP_FIRST_SENSOR_US  # host µs: time_base / 1000 + packet time
    # test_2.py's sum of t: its t is relative to the first sensor time (int32 µs)
    assert int((ev.t_us - MCAP_FIRST_SENSOR_US).sum()) == 335_555_680_277
    assert bag.dropped_events == 0 and bag.clamped_events == 0


def test_single_storage_file_reads_like_its_folder(mcap_bag, tmp_path):
    _, ev = mcap_bag
    single = read_events(MCAP / "test_events_2_0.mcap")
    np.testing.assert_array_equal(single.t_us, ev.t_us)
    np.testing.assert_array_equal(single.x, ev.x)
    lost = tmp_path / "lost_metadata"  # a folder whose metadata.yaml is gone
    lost.mkdir()
    (lost / "test_events_2_0.mcap").symlink_to(MCAP / "test_events_2_0.mcap")
    assert len(read_events(lost)) == len(ev)
    renamed = tmp_path / "no_suffix"  # storage from the content, not the name
    renamed.write_bytes((MCAP / "test_events_2_0.mcap").read_bytes())
    assert len(read_events(renamed)) == len(ev)


# -- synthetic bags, one per encoding -------------------------------------------------------------

def _packet(encoding, payload, time_base=0, width=64, height=48, stamp_ns=0):
    return dict(encoding=encoding, events=bytes(payload), time_base=time_base, width=width,
                height=height, stamp_ns=stamp_ns)


def _libcaer(x, y, p, ts_us):
    data = (np.asarray(x, np.uint32) << 17) | (np.asarray(y, np.uint32) << 2) \
        | (np.asarray(p, np.uint32) << 1) | 1
    return np.stack([data, np.asarray(ts_us, np.int64).astype(np.uint32)], 1).astype("<u4").tobytes()


def test_libcaer_rollover_inside_a_packet_is_unwrapped(tmp_path):
    near_end = (1 << 31) - 3
    ts = [near_end, near_end + 2, 1, 5]  # int32 µs: wraps after 2^31 - 1
    bag = write_event_bag(tmp_path / "bag", [
        _packet("libcaer", _libcaer([1, 2, 3, 4], [5, 6, 7, 8], [0, 1, 1, 0], ts),
                time_base=1_000_000_123_456),
        _packet("libcaer", _libcaer([9], [9], [1], [10]), time_base=1_000_000_123_456 + (1 << 31) * 1000,
                stamp_ns=1)])
    ev = read_events(bag)
    base = 1_000_000_123  # time_base ns -> µs
    expected = [base + near_end, base + near_end + 2, base + (1 << 31) + 1, base + (1 << 31) + 5,
                base + (1 << 31) + 10]
    assert ev.t_us.tolist() == expected
    assert ev.x.tolist() == [1, 2, 3, 4, 9] and ev.y.tolist() == [5, 6, 7, 8, 9]
    assert ev.p.tolist() == [0, 1, 1, 0, 1]


def _cmp_words(*words):
    return np.array([(code << 12) | value for code, value in words], "<u2").tobytes()


def test_libcaer_cmp_vectors_and_state_across_packets(tmp_path):
    TH, TL, AX, AY, VB, V8 = range(6)
    first = _cmp_words((TH, 1), (TL, 5), (AX, 10), (AY, 3 | 0x800), (VB, 20), (V8, 0b101),
                       (V8, 0b1), (TL, 9), (AY, 7))
    # x = 10, the vector base (36) and polarity (0) carry into the next packet; its time restarts
    second = _cmp_words((TL, 2), (V8, 0b10), (AX, 400), (AY, 1))
    bag = write_event_bag(tmp_path / "bag", [
        _packet("libcaer_cmp", first, time_base=5_000_000, width=346, height=260),
        _packet("libcaer_cmp", second, time_base=10_000_000, width=346, height=260, stamp_ns=1)])
    with open_events(bag) as src:
        ev = src.read_all()
        assert src.dropped_events == 1  # x = 400 is outside 346 × 260
    t1 = 5000 + (1 << 12) + 5
    assert ev.t_us.tolist() == [t1, t1, t1, t1, 5000 + (1 << 12) + 9, 10_002]
    assert ev.x.tolist() == [10] * 6
    assert ev.y.tolist() == [3, 20, 22, 28, 7, 37]
    assert ev.p.tolist() == [1, 0, 0, 0, 0, 0]


def test_evt3_split_anywhere_across_messages_equals_one_decode(tmp_path):
    rng = np.random.default_rng(4)
    n = 3000
    t = np.sort(rng.integers(0, 40_000, n))
    x, y, p = rng.integers(0, 64, n), rng.integers(0, 48, n), rng.integers(0, 2, n)
    words = encode_evt3(t, x, y, p)
    cuts = np.sort(rng.choice(np.arange(1, words.size), 40, replace=False))
    packets = [_packet("evt3", part.tobytes(), stamp_ns=i) for i, part in enumerate(np.split(words, cuts))]
    bag = write_event_bag(tmp_path / "bag", packets, storage="mcap")
    ref, _ = decode_evt3(words, Evt3State())
    # blocks of ~1 message each: the decoder state crosses block boundaries too, and a block
    # decoded again (from its handle) gives the same events
    for block_bytes in (1 << 20, 100):
        with RosbagReader(bag, block_bytes=block_bytes) as src:
            ev = src.read_all()
            again = np.concatenate([src._decode(b.handle).t_us for b in src._blocks])
        np.testing.assert_array_equal(ev.t_us, ref.t_us)
        np.testing.assert_array_equal(ev.x, ref.x)
        np.testing.assert_array_equal(ev.y, ref.y)
        np.testing.assert_array_equal(again, ref.t_us)
    assert (ev.width, ev.height) == (64, 48) and len(src._blocks) > 20


# -- topics and damaged bags ----------------------------------------------------------------------

def _evt3_bag(path, **kw):
    words = encode_evt3(np.array([100, 200]), np.array([1, 2]), np.array([3, 4]), np.array([0, 1]))
    return write_event_bag(path, [_packet("evt3", words.tobytes())], **kw)


def test_topic_selection(tmp_path):
    assert RosbagReader(_evt3_bag(tmp_path / "one", topic="/cam/events")).topic == "/cam/events"
    only_other = _evt3_bag(tmp_path / "other", other_topics=("/imu",))
    with pytest.raises(EvaedgeError, match=r"topic /imu is std_msgs/msg/Header.*topics: /event_camera"):
        RosbagReader(only_other, topic="/imu")
    with pytest.raises(EvaedgeError, match="topic /nope is not in the bag"):
        open_events(only_other, topic="/nope")


def _two_topic_bag(path):
    from evaedge.events.rosbag import EVENT_PACKET, typestore
    from evaedge.io.flowbag import _open_writer

    store, writer = typestore(), _open_writer(path, "sqlite3")
    words = encode_evt3(np.array([100]), np.array([1]), np.array([3]), np.array([1]))
    for topic in ("/left/events", "/right/events"):
        conn = writer.add_connection(topic, EVENT_PACKET, typestore=store)
        msg = store.types[EVENT_PACKET](
            header=store.types["std_msgs/msg/Header"](
                stamp=store.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
            height=48, width=64, seq=0, time_base=0, encoding="evt3", is_bigendian=False,
            events=np.frombuffer(words.tobytes(), np.uint8))
        writer.write(conn, 0, store.serialize_cdr(msg, EVENT_PACKET))
    writer.close()
    return path


def test_two_event_topics_need_topic(tmp_path):
    bag = _two_topic_bag(tmp_path / "stereo")
    with pytest.raises(EvaedgeError, match=r"2 EventPacket topics \(/left/events, /right/events\).*--topic"):
        open_events(bag)
    assert RosbagReader(bag, topic="/right/events").topic == "/right/events"
    out = tmp_path / "right.h5"
    result = runner.invoke(app, ["convert", str(bag), str(out), "--topic", "/right/events"])
    assert result.exit_code == 0, result.output
    assert len(read_events(out)) == 1


def _one_line_failure(args, pattern):
    result = runner.invoke(app, list(map(str, args)))
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and pattern in lines[0], result.stderr
    assert "Traceback" not in result.output


def test_bad_bags_fail_in_one_line(tmp_path):
    no_events = write_event_bag(tmp_path / "imu_only", [], topic=None, other_topics=("/imu",))
    _one_line_failure(["convert", no_events, tmp_path / "o.h5"],
                      "no event_camera_msgs/msg/EventPacket topic; topics: /imu (std_msgs/msg/Header)")
    empty = write_event_bag(tmp_path / "empty", [])
    _one_line_failure(["run", empty, "-o", tmp_path / "o.h5"], "topic /event_camera/events has no messages")
    unknown = write_event_bag(tmp_path / "mono", [_packet("mono", b"\0" * 16)])
    _one_line_failure(["convert", unknown, tmp_path / "o.h5"], "encoding 'mono'; supported: evt3")
    good = _evt3_bag(tmp_path / "good", storage="mcap")
    cut_mcap = tmp_path / "cut.mcap"
    data = (good / "good.mcap").read_bytes()
    cut_mcap.write_bytes(data[: len(data) // 2])
    _one_line_failure(["convert", cut_mcap, tmp_path / "o.h5"], "cut.mcap: cannot")
    db3 = _evt3_bag(tmp_path / "db3") / "db3.db3"
    cut_db3 = tmp_path / "cut.db3"
    cut_db3.write_bytes(db3.read_bytes()[:3000])
    _one_line_failure(["convert", cut_db3, tmp_path / "o.h5"], "cut.db3: cannot")
    _one_line_failure(["convert", tmp_path / "o.h5", tmp_path / "p.h5", "--topic", "/x"], "no such file")
    assert not (tmp_path / "o.h5").exists()


# -- run on a bag; flows out as a bag -------------------------------------------------------------

def test_run_a_bag_to_h5_and_to_a_flows_bag(tmp_path, mcap_bag, toy_onnx_dynamic):
    from rosbags.rosbag2.storage_mcap import McapReader

    from evaedge.events.rosbag import typestore

    h5, bag = tmp_path / "flows.h5", tmp_path / "flows.mcap"
    start = MCAP_FIRST_SENSOR_US + 850_000  # the bag's last 150 ms keep the test short
    for out in (h5, bag):
        result = runner.invoke(app, ["run", str(MCAP), "-m", str(toy_onnx_dynamic), "-o", str(out),
                                     "--threads", "1", "--start-us", str(start)])
        assert result.exit_code == 0, result.output
    flows = read_flow_file(h5)
    assert flows.flow.shape[1:] == (2, 260, 346) and flows.window_start_us[0] == start
    assert len(flows.t_us) >= 20 and np.abs(flows.flow).max() > 0
    store, reader = typestore(), McapReader(bag)
    reader.open()
    assert {c.topic for c in reader.connections} == {FLOW_TOPIC, WINDOW_START_TOPIC}
    images, starts = [], []
    for conn, t_ns, raw in reader.messages(reader.connections):
        msg = store.deserialize_cdr(raw, conn.msgtype)
        (images if conn.topic == FLOW_TOPIC else starts).append((t_ns, msg))
    reader.close()
    assert len(images) == len(starts) == len(flows.t_us)
    for k in (0, len(images) - 1):
        t_ns, img = images[k]
        assert t_ns == flows.t_us[k] * 1000 and (img.encoding, img.height, img.width) == ("32FC2", 260, 346)
        assert img.header.stamp.sec * 10**9 + img.header.stamp.nanosec == t_ns
        flow = img.data.view("<f4").reshape(260, 346, 2)
        np.testing.assert_array_equal(np.moveaxis(flow, -1, 0), flows.flow[k])
        stamp = starts[k][1].stamp
        assert stamp.sec * 10**6 + stamp.nanosec // 1000 == flows.window_start_us[k]
