"""ROS 2 bags written with `rosbags`: the flows of `evaedge run -o flows.mcap`, and EventPacket bags
(for tests and for users who want a small bag of synthetic events).

Flows bag (one MCAP file; `ros2 bag play flows.mcap`, on Humble `ros2 bag play -s mcap flows.mcap`):
- topic `/evaedge/flow`, `sensor_msgs/msg/Image`, encoding `32FC2`, one message per frame:
  height × width pixels of (dx, dy) float32 little-endian, step = 8·width; header.stamp and the
  bag's log time = the frame's bin time t_us; header.frame_id = `evaedge_flow`. The flow is the
  displacement in pixels from the window start to t_us (as in flows.h5).
- topic `/evaedge/flow/window_start`, `std_msgs/msg/Header`, one message per frame with the same
  log time: header.stamp = the window start of that frame.
Times are the recording's µs as ROS time (evt3 bags count from the camera's start, so their
stamps are small, near 1970).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output, remove_stale_temporaries, write_fault
from evaedge.events.rosbag import EVENT_PACKET, typestore

FLOW_TOPIC = "/evaedge/flow"
WINDOW_START_TOPIC = "/evaedge/flow/window_start"
FLOW_FRAME_ID = "evaedge_flow"


def _open_writer(folder: Path, storage: str):
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(folder, version=9, storage_plugin=plugin)
    writer.open()
    return writer


def _stamp(store, t_ns: int):
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(store, t_ns: int, frame_id: str):
    return store.types["std_msgs/msg/Header"](stamp=_stamp(store, t_ns), frame_id=frame_id)


class FlowBagWriter:
    """FlowWriter's interface (append / close / context manager), writing one MCAP file at
    `path` atomically (a temporary bag folder, whose .mcap is renamed into place)."""

    def __init__(self, path, height: int, width: int, attrs: dict | None = None, final_bin: int = 0):
        self.path = os.fspath(path)
        self._final_bin = final_bin  # t − window start of the frames kept (0: all)
        self.height, self.width = height, width
        self.count = 0
        self._store = typestore()
        remove_stale_temporaries(self.path)
        # a folder named like AtomicOutput's temporary files, so a later run knows it for a
        # killed run's (.NAME.tmp-PID.d)
        self._tmp = Path(self.path).with_name(f".{Path(self.path).name}.tmp-{os.getpid()}.d")
        self._folder, self._writer = self._tmp / Path(self.path).stem, None
        with self._faults():
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp.mkdir(parents=True)
            self._writer = _open_writer(self._folder, "mcap")
            self._flow = self._writer.add_connection(FLOW_TOPIC, "sensor_msgs/msg/Image",
                                                     typestore=self._store)
            self._start = self._writer.add_connection(WINDOW_START_TOPIC, "std_msgs/msg/Header",
                                                      typestore=self._store)

    @contextlib.contextmanager
    def _faults(self):
        """A write fault (full disk, size limit) as one EvaedgeError naming the output; the
        temporary folder goes."""
        try:
            yield
        except OSError as exc:
            self._abandon()
            raise write_fault(self.path, exc) from None

    def _abandon(self) -> None:
        with contextlib.suppress(Exception):  # the writer may fail again on its way out
            if getattr(self, "_writer", None) is not None:
                self._writer.close()
        self._writer = None
        shutil.rmtree(self._tmp, ignore_errors=True)

    def append(self, flow: np.ndarray, t_us: int, window_start_us: int, valid=None) -> None:
        if self._final_bin and (t_us - window_start_us) != self._final_bin:
            return
        data = np.ascontiguousarray(np.moveaxis(np.asarray(flow, "<f4"), 0, -1)).view(np.uint8)
        t_ns = int(t_us) * 1000
        image = self._store.types["sensor_msgs/msg/Image"](
            header=_header(self._store, t_ns, FLOW_FRAME_ID), height=self.height, width=self.width,
            encoding="32FC2", is_bigendian=0, step=8 * self.width, data=data.reshape(-1))
        start = _header(self._store, int(window_start_us) * 1000, FLOW_FRAME_ID)
        with self._faults():
            self._writer.write(self._flow, t_ns, self._store.serialize_cdr(image, image.__msgtype__))
            self._writer.write(self._start, t_ns, self._store.serialize_cdr(start, start.__msgtype__))
        self.count += 1

    def close(self, ok: bool = True) -> None:
        if self._writer is None:
            return
        try:
            with self._faults():
                self._writer.close()
                self._writer = None
                if ok:
                    with atomic_output(self.path) as tmp:
                        os.replace(self._folder / f"{self._folder.name}.mcap", tmp)
        finally:
            self._writer = None
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)


def write_event_bag(path, packets: list[dict], topic: str | None = "/event_camera/events",
                    storage: str = "sqlite3", other_topics: tuple[str, ...] = ()) -> Path:
    """A rosbag2 folder at `path` with one EventPacket message per dict of `packets` (keys:
    encoding, events (bytes), time_base, width, height, stamp_ns); `other_topics` get one
    std_msgs/Header message each (topic=None: no EventPacket topic). Returns the folder."""
    folder = Path(path)
    if folder.exists():
        raise EvaedgeError(f"{folder}: exists already")
    store = typestore()
    writer = _open_writer(folder, storage)
    conn = None if topic is None else writer.add_connection(topic, EVENT_PACKET, typestore=store)
    for seq, pk in enumerate(packets if conn is not None else []):
        msg = store.types[EVENT_PACKET](
            header=_header(store, pk["stamp_ns"], "camera"), height=pk["height"], width=pk["width"],
            seq=seq, time_base=pk["time_base"], encoding=pk["encoding"], is_bigendian=False,
            events=np.frombuffer(pk["events"], np.uint8))
        writer.write(conn, pk["stamp_ns"], store.serialize_cdr(msg, EVENT_PACKET))
    for name in other_topics:
        other = writer.add_connection(name, "std_msgs/msg/Header", typestore=store)
        writer.write(other, 0, store.serialize_cdr(_header(store, 0, "x"), "std_msgs/msg/Header"))
    writer.close()
    return folder
