"""ROS bag reader: ROS1 ``.bag`` files and ROS2 bag folders (sqlite3 / mcap), without ROS.

Reads ``sensor_msgs/Imu`` (header stamp, ``angular_velocity``, ``linear_acceleration``) and
``sensor_msgs/Image`` (``mono8`` / ``8UC1`` / ``bgr8`` / ``rgb8``, turned to grayscale) or
``sensor_msgs/CompressedImage`` (``cv2.imdecode``) through the optional package ``rosbags``
(``pip install rosbags``), imported only when a bag is opened.

Times are the messages' header stamps (float64 seconds ``ns * 1e-9``, exact ns kept), not the
recording times. The bag is indexed once when opened (IMU values kept, images only located);
everything is validated then and problems raise :class:`RosbagError` naming the bag and topic.
Images are decoded when asked for, reading the bag forward (random access seeks).

:class:`RosbagDataset` has the query API of :class:`~openvins_py.datasets.euroc.EurocDataset`
(``frames``, ``measurements``, ``imu_between``, ``stereo_pairs``, ``load_image``), so the EuRoC
runner runs on a bag unchanged.
"""
from dataclasses import dataclass, field
import logging
from pathlib import Path

import cv2
import numpy as np

from ..utils.input_checks import DEFAULT_MAX_ACCEL, DEFAULT_MAX_GYRO, imu_reading_problem
from .euroc import GAP_FACTOR, EurocDataset, EurocError, EurocGroundTruth, _read_csv
from .imu_gaps import IMU_GAP_PERIODS, IMU_MAX_GAP, check_imu_gaps

__all__ = ["RosbagDataset", "RosbagError", "BagCamera", "camera_topics", "load_groundtruth", "DEFAULT_IMU_TOPIC",
           "IMU_TYPE", "IMAGE_TYPE", "COMPRESSED_IMAGE_TYPE", "SUPPORTED_ENCODINGS"]

log = logging.getLogger("openvins_py")

DEFAULT_IMU_TOPIC = "/imu0"
IMU_TYPE = "sensor_msgs/msg/Imu"
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
# encoding -> (channels, cv2 conversion to gray or None)
SUPPORTED_ENCODINGS = {"mono8": (1, None), "8uc1": (1, None),
                       "bgr8": (3, cv2.COLOR_BGR2GRAY), "rgb8": (3, cv2.COLOR_RGB2GRAY)}
INSTALL_HINT = "pip install rosbags  (or: pip install 'openvins_py[bags]')"
# Reading forward past this much recording time [ns] to reach an image costs more than a seek.
SEEK_AHEAD_NS = 1_000_000_000
# Decoded-ahead messages of other cameras kept while reading forward.
MAX_BUFFERED = 32


class RosbagError(EurocError):
    """A bag that cannot be used; the message names the bag and, when known, the topic and
    message index (0-based, in recording order on that topic)."""


def _rosbags():
    """The ``rosbags`` pieces used here, imported on first use (optional dependency)."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise RosbagError(f"reading ROS bags needs the optional package 'rosbags' ({exc}): "
                          f"{INSTALL_HINT}") from None
    return AnyReader, Stores, get_typestore


def _norm_type(msgtype):
    """``sensor_msgs/Image`` (ROS1 spelling) -> ``sensor_msgs/msg/Image``."""
    parts = str(msgtype).split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else str(msgtype)


def _stamp_ns(msg):
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


@dataclass
class BagCamera:
    """One camera topic of the bag, as found when indexing it."""
    cam_id: int
    topic: str
    msgtype: str                    # IMAGE_TYPE or COMPRESSED_IMAGE_TYPE
    timestamps_ns: np.ndarray       # (N,) int64 header stamps, strictly increasing
    bag_times_ns: np.ndarray = field(repr=False, default=None)   # (N,) recording times
    resolution: tuple = None        # (width, height); None for compressed until one is decoded
    encoding: str = ""              # raw images: the encoding of the first message
    calib: object = None            # the config's CameraCalib, when given

    @property
    def times(self):
        """Image times [s] (float64)."""
        return self.timestamps_ns * 1e-9

    def __len__(self):
        return self.timestamps_ns.shape[0]


def _check_stamps(t_ns, where):
    """Strictly increasing header stamps (in recording order), else a clear error."""
    dt = np.diff(t_ns)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        kind = "duplicated" if dt[bad[0]] == 0 else "decreasing"
        hint = " (a zero stamp: the publisher did not fill the header)" if t_ns[k] == 0 else ""
        raise RosbagError(f"{where}: message {k} has a {kind} header stamp {int(t_ns[k])} ns "
                          f"(message {k - 1}: {int(t_ns[k - 1])} ns){hint}; stamps must strictly "
                          f"increase ({bad.size} such message(s))")


def camera_topics(cameras):
    """``{cam_id: topic}`` from the config's cameras: their Kalibr ``rostopic``, else the Kalibr
    default ``/cam{k}/image_raw``."""
    return {k: (c.rostopic or f"/cam{k}/image_raw") for k, c in enumerate(cameras)}


def load_groundtruth(path):
    """EuRoC ground truth (``state_groundtruth_estimate0`` csv layout, 17 columns) from a csv
    file, its folder, a ``mav0`` folder or a sequence folder, as :class:`EurocGroundTruth`."""
    path = Path(path)
    if path.is_dir():
        for cand in (path / "data.csv", path / "state_groundtruth_estimate0" / "data.csv",
                     path / "mav0" / "state_groundtruth_estimate0" / "data.csv"):
            if cand.is_file():
                path = cand
                break
        else:
            raise RosbagError(f"ground truth: no data.csv in {path} (nor in its "
                              "[mav0/]state_groundtruth_estimate0/)")
    t_ns, v, lines = _read_csv(path, 17)
    qn = np.linalg.norm(v[:, 3:7], axis=1)
    bad = np.flatnonzero(np.abs(qn - 1.0) > 1e-2)
    if bad.size:
        raise RosbagError(f"{path}:{lines[bad[0]]}: quaternion norm {qn[bad[0]]:.4f} is not 1")
    return EurocGroundTruth(t_ns, v[:, 0:3].copy(), v[:, 3:7] / qn[:, None], v[:, 7:10].copy(),
                            v[:, 10:13].copy(), v[:, 13:16].copy())


def _image_to_gray(msg, msgtype, where):
    """A deserialized image message as a (H, W) uint8 array (a copy owning its memory)."""
    data = np.asarray(msg.data, dtype=np.uint8)
    if msgtype == COMPRESSED_IMAGE_TYPE:
        img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
        if img is None:
            raise RosbagError(f"{where}: cannot decode the compressed image (format "
                              f"{msg.format!r}, {data.size} bytes)")
        return img
    enc = str(msg.encoding)
    if enc.lower() not in SUPPORTED_ENCODINGS:
        raise RosbagError(f"{where}: image encoding {enc!r} is not supported (use "
                          "mono8, 8UC1, bgr8 or rgb8, or a CompressedImage)")
    ch, conversion = SUPPORTED_ENCODINGS[enc.lower()]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0 or step < w * ch or data.size < step * h:
        raise RosbagError(f"{where}: inconsistent image size: {w}x{h} {enc} with step {step} "
                          f"needs {step * h} bytes with step >= {w * ch}, got {data.size} bytes")
    rows = data[:step * h].reshape(h, step)[:, :w * ch]
    if conversion is None:
        return np.ascontiguousarray(rows).copy()
    return cv2.cvtColor(np.ascontiguousarray(rows).reshape(h, w, ch), conversion)


class RosbagDataset(EurocDataset):
    """IMU and camera streams of a ROS bag, with the query API of :class:`EurocDataset`.

    Parameters
    ----------
    path : ROS1 ``.bag`` file or ROS2 bag folder (holding ``metadata.yaml``).
    imu_topic : ``sensor_msgs/Imu`` topic (default ``/imu0``, the Kalibr default).
    cam_topics : ``{cam_id: topic}`` of ``sensor_msgs/Image`` or ``CompressedImage`` topics.
        Default: the ``rostopic`` of each of ``cameras`` (``/cam{k}/image_raw`` when empty);
        without ``cameras`` every image topic of the bag, by name, as cam 0, 1, ...
    cameras : the config's :class:`~openvins_py.utils.sensor_calib.CameraCalib` list (index =
        cam id); when given, each camera topic's image size must equal its ``resolution``.
    groundtruth : optional EuRoC ground truth (see :func:`load_groundtruth`) or an
        :class:`EurocGroundTruth`; bags carry none of their own.
    gap_factor : IMU stamps further apart than this many nominal periods are a gap: accepted
        with a WARNING up to ``imu_max_gap`` seconds (propagated through), refused beyond.
    imu_rate_hz : nominal IMU rate; default the median of the IMU stamp differences.

    Attributes as :class:`EurocDataset`: ``imu`` (N,7) ``[t_s, wx, wy, wz, ax, ay, az]``,
    ``imu_timestamps_ns``, ``imu_rate_hz``, ``cameras`` ({cam_id: :class:`BagCamera`}),
    ``groundtruth``; plus ``path``, ``imu_topic``, ``topics`` ({topic: (msgtype, count)}).
    The bag stays open for image reading: :meth:`close` it (or use ``with``).
    """

    def __init__(self, path, imu_topic=DEFAULT_IMU_TOPIC, cam_topics=None, *, cameras=None,
                 groundtruth=None, gap_factor=GAP_FACTOR, imu_rate_hz=None,
                 imu_max_gyro=DEFAULT_MAX_GYRO, imu_max_accel=DEFAULT_MAX_ACCEL,
                 imu_max_gap=IMU_MAX_GAP):
        self.path = Path(path)
        self._imu_limits = (float(imu_max_gyro), float(imu_max_accel))
        self._imu_max_gap = float(imu_max_gap)
        self.root = self.path           # what EurocDataset-based messages name
        self.imu_source = f"{self.path} topic {imu_topic}"
        self.imu_topic = str(imu_topic)
        self.imu_sensor = {}            # no sensor.yaml: the IMU is the body frame (T_BS = I)
        self._reader = None
        self._cursor = None
        reader = self._open_reader()
        try:
            self.topics = {name: (_norm_type(info.msgtype), int(info.msgcount))
                           for name, info in reader.topics.items()}
            cam_topics = self._resolve_cam_topics(cam_topics, cameras)
            self._index(reader, cam_topics, cameras, float(gap_factor), imu_rate_hz)
        except BaseException:
            self.close()
            raise
        if groundtruth is None or isinstance(groundtruth, EurocGroundTruth):
            self.groundtruth = groundtruth
        else:
            self.groundtruth = load_groundtruth(groundtruth)

    # ------------------------------------------------------------------ opening
    def _open_reader(self):
        AnyReader, Stores, get_typestore = _rosbags()
        if not self.path.exists():
            raise RosbagError(f"missing bag: {self.path}")
        is_ros1 = self.path.suffix == ".bag"
        if not is_ros1 and not (self.path.is_dir() and (self.path / "metadata.yaml").is_file()):
            raise RosbagError(f"{self.path}: not a ROS bag (expected a ROS1 '.bag' file or a "
                              "ROS2 bag folder holding metadata.yaml)")
        # bags without embedded definitions fall back on the standard message types
        store = get_typestore(Stores.ROS1_NOETIC if is_ros1 else Stores.ROS2_HUMBLE)
        try:
            reader = AnyReader([self.path], default_typestore=store)
            reader.open()
        except Exception as exc:   # rosbags raises its own reader/typesys errors
            raise RosbagError(f"{self.path}: cannot open the bag: {exc}") from exc
        self._reader = reader
        return reader

    def _where(self, topic):
        return f"{self.path} topic {topic}"

    def _available(self):
        return ", ".join(f"{t} ({m}, {n} msgs)" for t, (m, n) in sorted(self.topics.items())) or "none"

    def _require_topic(self, topic, types, role):
        if topic not in self.topics:
            raise RosbagError(f"{self.path}: no {role} topic {topic!r}; the bag has: {self._available()}")
        msgtype = self.topics[topic][0]
        if msgtype not in types:
            raise RosbagError(f"{self._where(topic)}: {role} topic has type {msgtype}, expected "
                              f"{' or '.join(types)}")
        if self.topics[topic][1] == 0:
            raise RosbagError(f"{self._where(topic)}: no messages")
        return msgtype

    def _resolve_cam_topics(self, cam_topics, cameras):
        if cam_topics is None:
            if cameras is not None:
                cam_topics = camera_topics(cameras)
            else:
                found = sorted(t for t, (m, _) in self.topics.items()
                               if m in (IMAGE_TYPE, COMPRESSED_IMAGE_TYPE))
                if not found:
                    raise RosbagError(f"{self.path}: no image topic; the bag has: {self._available()}")
                cam_topics = dict(enumerate(found))
                log.info("%s: cameras from the image topics: %s", self.path, cam_topics)
        cam_topics = {int(k): str(v) for k, v in dict(cam_topics).items()}
        if not cam_topics:
            raise RosbagError(f"{self.path}: no camera topic given")
        if len(set(cam_topics.values())) != len(cam_topics):
            raise RosbagError(f"{self.path}: one topic for several cameras: {cam_topics}")
        if self.imu_topic in cam_topics.values():
            raise RosbagError(f"{self.path}: topic {self.imu_topic} given as IMU and camera")
        return cam_topics

    def _index(self, reader, cam_topics, cameras, gap_factor, imu_rate_hz):
        """One pass over the bag: IMU values, image stamps and sizes; then the checks."""
        self._require_topic(self.imu_topic, (IMU_TYPE,), "IMU")
        cam_types = {c: self._require_topic(t, (IMAGE_TYPE, COMPRESSED_IMAGE_TYPE), f"cam{c} image")
                     for c, t in cam_topics.items()}
        topic_cam = {t: c for c, t in cam_topics.items()}
        conns = [x for x in reader.connections if x.topic == self.imu_topic or x.topic in topic_cam]
        imu_t, imu_v = [], []
        stamps = {c: [] for c in cam_topics}
        bag_t = {c: [] for c in cam_topics}
        sizes = {c: [] for c in cam_topics}
        encodings = {}
        for conn, t_bag, raw in reader.messages(connections=conns):
            msg = self._deserialize(raw, conn)
            if conn.topic == self.imu_topic:
                imu_t.append(_stamp_ns(msg))
                w, a = msg.angular_velocity, msg.linear_acceleration
                imu_v.append((w.x, w.y, w.z, a.x, a.y, a.z))
                continue
            c = topic_cam[conn.topic]
            k = len(stamps[c])
            stamps[c].append(_stamp_ns(msg))
            bag_t[c].append(int(t_bag))
            if cam_types[c] == IMAGE_TYPE:
                enc = str(msg.encoding)
                if enc.lower() not in SUPPORTED_ENCODINGS:
                    raise RosbagError(f"{self._where(conn.topic)} message {k}: image encoding {enc!r} "
                                      "is not supported (use mono8, 8UC1, bgr8 or rgb8, or a "
                                      "CompressedImage)")
                encodings.setdefault(c, enc)
                sizes[c].append((int(msg.width), int(msg.height)))
        self._index_imu(np.array(imu_t, dtype=np.int64), np.array(imu_v, dtype=np.float64).reshape(-1, 6),
                        gap_factor, imu_rate_hz)
        self.cameras = {}
        for c, topic in cam_topics.items():
            where = self._where(topic)
            t_ns = np.array(stamps[c], dtype=np.int64)
            _check_stamps(t_ns, where)
            resolution = None
            if sizes[c]:
                wh = np.array(sizes[c], dtype=np.int64)
                odd = np.flatnonzero(np.any(wh != wh[0], axis=1))
                if odd.size:
                    raise RosbagError(f"{where} message {odd[0]}: image size {wh[odd[0], 0]}x"
                                      f"{wh[odd[0], 1]} differs from message 0 ({wh[0, 0]}x{wh[0, 1]})")
                resolution = (int(wh[0, 0]), int(wh[0, 1]))
            calib = cameras[c] if cameras is not None and c < len(cameras) else None
            self.cameras[c] = BagCamera(c, topic, cam_types[c], t_ns, np.array(bag_t[c], dtype=np.int64),
                                        resolution, encodings.get(c, ""), calib)
        for c, cam in self.cameras.items():
            if cam.calib is None:
                continue
            if cam.resolution is None:      # compressed: the first image tells the size
                self.load_image(c, 0)
            have, want = cam.resolution, tuple(int(v) for v in cam.calib.resolution)
            if have != want:
                raise RosbagError(f"{self._where(cam.topic)}: images are {have[0]}x{have[1]} but the "
                                  f"config's cam{c} says {want[0]}x{want[1]}")

    def _index_imu(self, t_ns, values, gap_factor, imu_rate_hz):
        where = self._where(self.imu_topic)
        if t_ns.size < 2:
            raise RosbagError(f"{where}: need at least two IMU messages, got {t_ns.size}")
        bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
        if bad.size:
            k = int(bad[0])
            raise RosbagError(f"{where} message {k} (stamp {int(t_ns[k])} ns): NaN or infinite value "
                              f"in angular_velocity/linear_acceleration {values[k].tolist()} "
                              f"({bad.size} such message(s))")
        bad = imu_reading_problem(values[:, 0:3], values[:, 3:6], *self._imu_limits)
        if bad is not None:
            k = int(bad[0])
            raise RosbagError(f"{where} message {k} (stamp {int(t_ns[k])} ns): {bad[1]}")
        _check_stamps(t_ns, where)
        dt = np.diff(t_ns)
        if imu_rate_hz is None:
            period_ns, what = float(np.median(dt)), "median period"
        else:
            if not float(imu_rate_hz) > 0:
                raise RosbagError(f"imu_rate_hz must be positive, got {imu_rate_hz!r}")
            period_ns, what = 1e9 / float(imu_rate_hz), "nominal period"
        # steps over gap_factor periods are gaps: up to imu_max_gap s logged (the propagator
        # runs through them), longer refused; "line" = message number on the topic
        self.imu_gaps = check_imu_gaps(f"{where} ({what} {period_ns * 1e-9:.4f} s) message", t_ns,
                                       np.arange(t_ns.size), gap_factor * period_ns * 1e-9 / IMU_GAP_PERIODS,
                                       self._imu_max_gap, RosbagError)
        self.imu_rate_hz = 1e9 / period_ns
        self.imu_timestamps_ns = t_ns
        self.imu = np.column_stack([t_ns * 1e-9, values])

    def _deserialize(self, raw, conn):
        try:
            return self._reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            raise RosbagError(f"{self._where(conn.topic)}: cannot deserialize a {conn.msgtype} "
                              f"message: {exc}") from exc

    # ------------------------------------------------------------------ images
    def _cam(self, cam_id):
        if int(cam_id) not in self.cameras:
            raise KeyError(f"RosbagDataset({self.path}): no camera {cam_id!r}; have {self.cam_ids}")
        return self.cameras[int(cam_id)]

    def image_path(self, cam_id, index):
        """Where image ``index`` of ``cam_id`` lives: ``'<bag>:<topic>#<index>'`` (a label)."""
        return f"{self.path}:{self._cam(cam_id).topic}#{int(index)}"

    def load_image(self, cam_id, index):
        """Image ``index`` of camera ``cam_id`` as a (H,W) uint8 grayscale array (read now)."""
        cam = self._cam(cam_id)
        index = int(index)
        if not 0 <= index < len(cam):
            raise IndexError(f"{self._where(cam.topic)}: image index {index} out of range "
                             f"(0..{len(cam) - 1})")
        if self._reader is None:
            self._open_reader()
        if self._cursor is None:
            self._cursor = _ForwardReader(self)
        msg = self._cursor.get(cam, index)
        img = _image_to_gray(msg, cam.msgtype, f"{self._where(cam.topic)} message {index}")
        size = (img.shape[1], img.shape[0])
        if cam.resolution is None:
            cam.resolution = size
        elif size != tuple(cam.resolution):
            raise RosbagError(f"{self._where(cam.topic)} message {index}: image is {size[0]}x{size[1]}, "
                              f"expected {cam.resolution[0]}x{cam.resolution[1]}")
        return img

    def make_camera(self, cam_id):
        """The :mod:`openvins_py.cam` model of ``cam_id`` from the config given as ``cameras``."""
        from ..cam import make_camera
        calib = self._cam(cam_id).calib
        if calib is None:
            raise RosbagError(f"{self.path}: a bag has no calibration; pass the config's cameras")
        return make_camera(calib.model, calib.intrinsics, calib.distortion, calib.resolution)

    # ------------------------------------------------------------------ lifetime
    def close(self):
        """Close the bag (it is reopened when an image is asked for)."""
        reader, self._reader, self._cursor = self._reader, None, None
        if reader is not None:
            try:
                reader.close()
            except Exception:   # already closed / half-open after a failed open
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __del__(self):
        if getattr(self, "_reader", None) is not None:
            self.close()

    def __getstate__(self):       # picklable (worker processes reopen the bag)
        state = self.__dict__.copy()
        state["_reader"] = state["_cursor"] = None
        return state

    def __repr__(self):
        cams = ", ".join(f"cam{c}: {v.topic} {len(v)} images" for c, v in self.cameras.items())
        gt = "none" if self.groundtruth is None else f"{len(self.groundtruth)} states"
        return (f"RosbagDataset({self.path}, imu: {self.imu_topic} {self.imu.shape[0]} samples at "
                f"{self.imu_rate_hz:.4g} Hz, {cams}, groundtruth: {gt})")


class _ForwardReader:
    """Image messages by (camera, index), reading the bag forward from the last position and
    keeping the other cameras' messages met on the way; seeks when the image is behind or far
    ahead. Messages are matched by header stamp, so recording-time ties cannot mix them up."""

    def __init__(self, ds):
        self.ds = ds
        self.topic_cam = {cam.topic: cam for cam in ds.cameras.values()}
        self.conns = [x for x in ds._reader.connections if x.topic in self.topic_cam]
        self.it = None
        self.pos_ns = None            # recording time of the last message read
        self.buffer = {}              # (cam_id, stamp_ns) -> message

    def get(self, cam, index):
        key = (cam.cam_id, int(cam.timestamps_ns[index]))
        if key in self.buffer:
            return self.buffer.pop(key)
        t_bag = int(cam.bag_times_ns[index])
        if self.it is None or not self.pos_ns <= t_bag <= self.pos_ns + SEEK_AHEAD_NS:
            self._seek(t_bag)
        msg = self._forward(key, t_bag)
        if msg is None:               # read past it (it was taken before): from its time again
            self._seek(t_bag)
            msg = self._forward(key, t_bag)
        if msg is None:
            raise RosbagError(f"{self.ds._where(cam.topic)} message {index}: not found when reading "
                              f"the bag again (stamp {key[1]} ns); has the bag changed?")
        return msg

    def _seek(self, t_bag):
        self.it = self.ds._reader.messages(connections=self.conns, start=t_bag)
        self.pos_ns = t_bag

    def _forward(self, key, t_bag):
        """Read on until the message ``key`` (returned) or past ``t_bag`` (None)."""
        for conn, t, raw in self.it:
            self.pos_ns = int(t)
            msg = self.ds._deserialize(raw, conn)
            got = (self.topic_cam[conn.topic].cam_id, _stamp_ns(msg))
            if got == key:
                return msg
            self.buffer[got] = msg
            if len(self.buffer) > MAX_BUFFERED:
                self.buffer.pop(next(iter(self.buffer)))
            if self.pos_ns > t_bag:
                return None
        self.it = None
        return None
