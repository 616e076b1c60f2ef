"""RosbagDataset on ROS1 and ROS2 bags written here with the rosbags writer API.

The bags hold ~20 stereo frames of the real EuRoC snippet (synthetic images when it is absent)
and a few hundred 200 Hz IMU messages; recording times lag the header stamps (as a recorder's
do), so reading in stamp order is tested, not just reading in file order.
"""
import json
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from openvins_py.datasets.euroc import EurocDataset, EurocError  # noqa: E402
from openvins_py.datasets.rosbag import (RosbagDataset, RosbagError, camera_topics,  # noqa: E402
                                         load_groundtruth)
from openvins_py.utils.sensor_calib import CameraCalib  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
EUROC = REPO.parent / "shared" / "data" / "euroc_micro"
HAVE_EUROC = (EUROC / "mav0").is_dir()
CONFIG = REPO / "configs" / "euroc_mav" / "estimator_config.yaml"
CAM0, CAM1, IMU = "/cam0/image_raw", "/cam1/image_raw", "/imu0"
N_FRAMES = 20
IMU_LAG_NS, IMAGE_LAG_NS = 1_000_000, 30_000_000   # recording time - header stamp
T0 = 1_403_715_273_262_142_976

STORES = {1: get_typestore(Stores.ROS1_NOETIC), 2: get_typestore(Stores.ROS2_HUMBLE)}


# ------------------------------------------------------------------------------ bag writing
def _header(ts, stamp_ns, frame_id="frame"):
    Time, Header = ts.types["builtin_interfaces/msg/Time"], ts.types["std_msgs/msg/Header"]
    stamp = Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    if "seq" in Header.__dataclass_fields__:
        return Header(seq=0, stamp=stamp, frame_id=frame_id)
    return Header(stamp=stamp, frame_id=frame_id)


def imu_msg(ts, stamp_ns, w, a):
    V, Q = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]
    cov = np.zeros(9)
    return ts.types["sensor_msgs/msg/Imu"](
        header=_header(ts, stamp_ns, "imu4"), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=cov, angular_velocity=V(x=float(w[0]), y=float(w[1]), z=float(w[2])),
        angular_velocity_covariance=cov,
        linear_acceleration=V(x=float(a[0]), y=float(a[1]), z=float(a[2])),
        linear_acceleration_covariance=cov)


def image_msg(ts, stamp_ns, img, encoding="mono8", pad=0):
    h, w = img.shape[:2]
    ch = 1 if img.ndim == 2 else img.shape[2]
    rows = np.zeros((h, w * ch + pad), np.uint8)
    rows[:, :w * ch] = img.reshape(h, w * ch)
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, stamp_ns, "cam"), height=h, width=w, encoding=encoding, is_bigendian=0,
        step=w * ch + pad, data=rows.reshape(-1))


def compressed_msg(ts, stamp_ns, data, fmt):
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=_header(ts, stamp_ns, "cam"), format=fmt, data=np.frombuffer(data, np.uint8))


def write_bag(path, ros, messages):
    """``messages``: ``(topic, msgtype, recording_time_ns, message)``; written in recording-time
    order into a ROS1 ``.bag`` (``ros=1``) or a ROS2 sqlite3 bag folder (``ros=2``)."""
    ts = STORES[ros]
    writer = Writer1(path) if ros == 1 else Writer2(path, version=9)
    with writer:
        conns = {}
        for topic, msgtype, t_bag, msg in sorted(messages, key=lambda m: m[2]):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            raw = ts.serialize_ros1(msg, msgtype) if ros == 1 else ts.serialize_cdr(msg, msgtype)
            writer.write(conns[topic], int(t_bag), raw)
    return path


def stream_messages(ros, imu, frames, cam_topics=(CAM0, CAM1), encodings=("mono8", "mono8")):
    """IMU rows ``[t_ns, w(3), a(3)]`` (object arrays: exact int stamps; an 8th entry overrides
    the recording time) and frames ``(t_ns, [img per camera or None])`` as messages."""
    ts = STORES[ros]
    out = [(IMU, "sensor_msgs/msg/Imu", int(r[7]) if len(r) > 7 else int(r[0]) + IMU_LAG_NS,
            imu_msg(ts, int(r[0]), r[1:4], r[4:7])) for r in imu]
    for t_ns, imgs in frames:
        for topic, enc, img in zip(cam_topics, encodings, imgs):
            if img is None:
                continue
            if enc == "bgr8":
                img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            out.append((topic, "sensor_msgs/msg/Image", t_ns + IMAGE_LAG_NS, image_msg(ts, t_ns, img, enc)))
    return out


# ------------------------------------------------------------------------------ source data
@pytest.fixture(scope="module")
def source():
    """``imu_ns`` (N,) int64 stamps, ``imu`` (N,6) ``[w, a]``, ``frames`` [(t_ns, [img0, img1])]:
    the real snippet's first frames and the IMU around them, else synthetic data."""
    if HAVE_EUROC:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ds = EurocDataset(EUROC)
        frames = [(t, [ds.load_image(c, e[c]) for c in (0, 1)])
                  for t, e in ds.frames([0, 1], require_all=True)[:N_FRAMES]]
        lo, hi = frames[0][0] - 500_000_000, frames[-1][0] + 1_000_000_000   # IMU starts with cam0
        keep = (ds.imu_timestamps_ns >= lo) & (ds.imu_timestamps_ns <= hi)
        imu_ns, imu = ds.imu_timestamps_ns[keep], ds.imu[keep, 1:7]
    else:
        rng = np.random.default_rng(7)
        frames = [(T0 + k * 50_000_000, [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(2)])
                  for k in range(N_FRAMES)]
        imu_ns = T0 - 500_000_000 + 5_000_000 * np.arange(390, dtype=np.int64)
        imu = rng.normal(size=(390, 6)) + [0, 0, 0, 0, 0, 9.81]
    assert 300 <= imu_ns.size <= 500
    return {"imu_ns": imu_ns, "imu": imu, "frames": frames,
            "rows": [np.array([t, *v], dtype=object) for t, v in zip(imu_ns.tolist(), imu)]}


@pytest.fixture(scope="module")
def bags(source, tmp_path_factory):
    """The source as a ROS1 bag (cam1 as bgr8) and a ROS2 bag (both mono8)."""
    root = tmp_path_factory.mktemp("bags")
    rows = source["rows"]
    return {1: write_bag(root / "stereo.bag", 1, stream_messages(1, rows, source["frames"],
                                                                 encodings=("mono8", "bgr8"))),
            2: write_bag(root / "stereo_ros2", 2, stream_messages(2, rows, source["frames"]))}


def _small(tmp_path, ros=1, n_imu=300, n_img=6, edit_imu=None, edit_frames=None, name="small"):
    """A small synthetic bag (200 Hz IMU, 20 Hz 64x48 stereo); ``edit_*`` change the lists."""
    rng = np.random.default_rng(3)
    imu = [np.array([T0 + 5_000_000 * k, *rng.normal(size=6)], dtype=object) for k in range(n_imu)]
    frames = [(T0 + 100_000_000 + 50_000_000 * k,
               [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(2)]) for k in range(n_img)]
    if edit_imu:
        imu = edit_imu(imu)
    if edit_frames:
        frames = edit_frames(frames)
    path = tmp_path / (f"{name}.bag" if ros == 1 else name)
    return write_bag(path, ros, stream_messages(ros, imu, frames)), imu, frames


# ------------------------------------------------------------------------------ reading back
@pytest.mark.parametrize("ros", [1, 2])
def test_values_stamps_and_images_read_back(bags, source, ros):
    with RosbagDataset(bags[ros]) as ds:          # topics: every image topic, by name
        assert {c: cam.topic for c, cam in ds.cameras.items()} == {0: CAM0, 1: CAM1}
        assert ds.topics[IMU] == ("sensor_msgs/msg/Imu", len(source["rows"]))
        np.testing.assert_array_equal(ds.imu_timestamps_ns, source["imu_ns"])
        np.testing.assert_array_equal(ds.imu[:, 0], source["imu_ns"] * 1e-9)
        np.testing.assert_array_equal(ds.imu[:, 1:7], source["imu"])       # float64, bit-exact
        assert ds.imu_rate_hz == pytest.approx(200.0, rel=1e-3)
        stamps = np.array([t for t, _ in source["frames"]], dtype=np.int64)
        for c in (0, 1):
            np.testing.assert_array_equal(ds.cameras[c].timestamps_ns, stamps)
            # recording times are the stamps + lag: the index kept them apart
            np.testing.assert_array_equal(ds.cameras[c].bag_times_ns, stamps + IMAGE_LAG_NS)
            assert ds.cameras[c].resolution == source["frames"][0][1][c].shape[::-1]
            for k in (0, 7, N_FRAMES - 1):
                img = ds.load_image(c, k)
                assert img.dtype == np.uint8 and img.flags["C_CONTIGUOUS"]
                np.testing.assert_array_equal(img, source["frames"][k][1][c])
        assert ds.cameras[1].encoding == ("bgr8" if ros == 1 else "mono8")
        t, i0, i1 = ds.stereo_pairs()
        np.testing.assert_array_equal(t, stamps)


@pytest.mark.parametrize("ros", [1, 2])
def test_measurements_in_time_order(bags, source, ros):
    with RosbagDataset(bags[ros]) as ds:
        items = list(ds.measurements())
        kinds = [m[0] for m in items]
        times = np.array([m[1] for m in items])
        assert kinds.count("imu") == len(source["rows"]) and kinds.count("cam") == N_FRAMES
        assert np.all(np.diff(times) >= 0)
        # the recorder wrote every image 30 ms late, after later IMU messages: stamp order wins
        imu_pos = {m[1]: k for k, m in enumerate(items) if m[0] == "imu"}
        n_ties = 0
        for k, m in enumerate(items):
            if m[0] == "cam":
                assert set(m[2]) == {0, 1}
                if m[1] in imu_pos:                 # IMU first at equal times
                    assert imu_pos[m[1]] < k
                    n_ties += 1
        assert n_ties == N_FRAMES   # the images (real or synthetic) share IMU stamps
        cams = [m for m in items if m[0] == "cam"]
        for (t_ns, imgs), m in zip(source["frames"], cams):
            assert m[1] == t_ns * 1e-9
            for c in (0, 1):
                np.testing.assert_array_equal(m[2][c], imgs[c])
        # a window: inclusive bounds, like EurocDataset
        f_t = [t * 1e-9 for t, _ in source["frames"]]
        win = list(ds.measurements(start=f_t[5], end=f_t[10]))
        cam_t = [m[1] for m in win if m[0] == "cam"]
        assert cam_t == f_t[5:11]
        assert min(m[1] for m in win) >= f_t[5] and max(m[1] for m in win) <= f_t[10]
        assert [m[2] for m in ds.measurements(end=f_t[1], load_images=False) if m[0] == "cam"][0] \
            == {0: f"{ds.path}:{CAM0}#0", 1: f"{ds.path}:{CAM1}#0"}


@pytest.mark.skipif(not HAVE_EUROC, reason="workspace EuRoC snippet not available")
def test_same_stream_as_the_euroc_folder(bags, source):
    """Over the bag's span, the bag and the ASL folder give the same measurements."""
    f_t = [t * 1e-9 for t, _ in source["frames"]]
    lo, hi = f_t[0] - 0.3, f_t[-1] + 0.02     # the folder has more images after the bag's last
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = list(EurocDataset(EUROC).measurements(lo, hi, cam_ids=[0, 1], require_all=True))
    with RosbagDataset(bags[1]) as ds:
        got = list(ds.measurements(lo, hi))
    assert [(m[0], m[1]) for m in got] == [(m[0], m[1]) for m in ref]
    for a, b in zip(got, ref):
        if a[0] == "imu":
            np.testing.assert_array_equal(a[2], b[2])
            np.testing.assert_array_equal(a[3], b[3])
        else:
            for c in (0, 1):
                np.testing.assert_array_equal(a[2][c], b[2][c])


@pytest.mark.parametrize("ros", [1, 2])
def test_random_access_matches_sequential(bags, source, ros):
    with RosbagDataset(bags[ros]) as ds:
        order = [(c, k) for k in reversed(range(N_FRAMES)) for c in (1, 0)]
        order += [(0, 3), (0, 3), (1, 15), (0, 0), (1, 19), (1, 2)]
        for c, k in order:
            np.testing.assert_array_equal(ds.load_image(c, k), source["frames"][k][1][c])
        with pytest.raises(IndexError, match=f"{CAM0}.*index {N_FRAMES}"):
            ds.load_image(0, N_FRAMES)
        with pytest.raises(KeyError, match="no camera 5"):
            ds.load_image(5, 0)
    # closed: reopened on demand
    np.testing.assert_array_equal(ds.load_image(1, 4), source["frames"][4][1][1])
    ds.close()


def test_stereo_pairing_by_equal_stamps(tmp_path):
    def drop_and_shift(frames):
        out = []
        for k, (t, imgs) in enumerate(frames):
            if k == 2:
                imgs = [imgs[0], None]            # cam1 missed this frame
            out.append((t, imgs))
        out.append((frames[-1][0] + 20_000_000, [None, frames[0][1][1]]))   # cam1 alone, odd time
        return out
    path, _, frames = _small(tmp_path, edit_frames=drop_and_shift)
    with RosbagDataset(path, cam_topics={0: CAM0, 1: CAM1}) as ds:
        assert len(ds.cameras[0]) == 6 and len(ds.cameras[1]) == 6
        t, i0, i1 = ds.stereo_pairs()
        assert t.size == 5 and 2 not in i0.tolist()
        both = ds.frames([0, 1], require_all=True)
        assert [f[0] for f in both] == t.tolist()
        cams = [m[2] for m in ds.measurements() if m[0] == "cam"]
        assert [sorted(c) for c in cams] == [[0, 1], [0, 1], [0], [0, 1], [0, 1], [0, 1], [1]]
        cams = [m[2] for m in ds.measurements(require_all=True) if m[0] == "cam"]
        assert len(cams) == 5 and all(sorted(c) == [0, 1] for c in cams)
        mono = [m for m in ds.measurements(cam_ids=[1]) if m[0] == "cam"]
        assert len(mono) == 6


# ------------------------------------------------------------------------------ image formats
def test_encodings_padding_and_compressed(tmp_path):
    rng = np.random.default_rng(11)
    bgr = cv2.GaussianBlur(rng.integers(0, 256, (24, 40, 3), dtype=np.uint8), (5, 5), 1.5)
    bgr[:, :20, 2] = 255                          # strong red on the left: channel order matters
    rgb = bgr[:, :, ::-1].copy()
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    ts = STORES[1]
    ok, png = cv2.imencode(".png", gray)
    ok2, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok and ok2
    topics = {
        "/mono8": ("sensor_msgs/msg/Image", lambda t: image_msg(ts, t, gray, "mono8")),
        "/8uc1": ("sensor_msgs/msg/Image", lambda t: image_msg(ts, t, gray, "8UC1")),
        "/padded": ("sensor_msgs/msg/Image", lambda t: image_msg(ts, t, gray, "mono8", pad=8)),
        "/bgr8": ("sensor_msgs/msg/Image", lambda t: image_msg(ts, t, bgr, "bgr8")),
        "/rgb8": ("sensor_msgs/msg/Image", lambda t: image_msg(ts, t, rgb, "rgb8", pad=3)),
        "/png": ("sensor_msgs/msg/CompressedImage", lambda t: compressed_msg(ts, t, png.tobytes(), "png")),
        "/jpeg": ("sensor_msgs/msg/CompressedImage",
                  lambda t: compressed_msg(ts, t, jpg.tobytes(), "bgr8; jpeg compressed bgr8")),
        "/broken": ("sensor_msgs/msg/CompressedImage", lambda t: compressed_msg(ts, t, b"not an image", "jpeg")),
        "/mono16": ("sensor_msgs/msg/Image", lambda t: image_msg(ts, t, np.zeros((4, 8), np.uint8), "mono16")),
    }
    msgs = [(IMU, "sensor_msgs/msg/Imu", T0 + 5_000_000 * k, imu_msg(ts, T0 + 5_000_000 * k, [0, 0, 0], [0, 0, 9.8]))
            for k in range(40)]
    for topic, (mtype, make) in topics.items():
        msgs += [(topic, mtype, T0 + 50_000_000 * k + 7, make(T0 + 50_000_000 * k)) for k in range(3)]
    path = write_bag(tmp_path / "formats.bag", 1, msgs)
    for topic, want in (("/mono8", gray), ("/8uc1", gray), ("/padded", gray), ("/bgr8", gray),
                        ("/rgb8", gray), ("/png", gray)):
        with RosbagDataset(path, cam_topics={0: topic}) as ds:
            for k in (2, 0):
                np.testing.assert_array_equal(ds.load_image(0, k), want, err_msg=topic)
    # rgb8 read as bgr8 would differ: the reference is not trivially equal
    assert np.abs(cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY).astype(int) - gray).max() > 30
    with RosbagDataset(path, cam_topics={0: "/jpeg"}) as ds:
        img = ds.load_image(0, 1)
        assert img.shape == gray.shape and ds.cameras[0].resolution == (40, 24)
        assert np.abs(img.astype(int) - gray).mean() < 3.0
    with RosbagDataset(path, cam_topics={0: "/broken"}) as ds:
        with pytest.raises(RosbagError, match=r"formats\.bag topic /broken message 1: cannot decode"):
            ds.load_image(0, 1)
    with pytest.raises(RosbagError, match=r"formats\.bag topic /mono16 message 0: image encoding "
                                          r"'mono16' is not supported"):
        RosbagDataset(path, cam_topics={0: "/mono16"})
    # a compressed topic's size is checked against the config when opened
    with pytest.raises(RosbagError, match=r"/png: images are 40x24 but the config's cam0 says 752x480"):
        RosbagDataset(path, cam_topics={0: "/png"}, cameras=[CameraCalib()])


# ------------------------------------------------------------------------------ config topics
def test_topics_and_sizes_from_the_config(tmp_path):
    path, _, frames = _small(tmp_path)
    cams = [CameraCalib(cam_id=0, rostopic=CAM1, resolution=(64, 48)),   # swapped on purpose
            CameraCalib(cam_id=1, rostopic="", resolution=(64, 48))]      # empty: Kalibr default
    assert camera_topics(cams) == {0: CAM1, 1: CAM1}
    with pytest.raises(RosbagError, match="one topic for several cameras"):
        RosbagDataset(path, cameras=cams)
    cams[1].rostopic = CAM0
    with RosbagDataset(path, cameras=cams) as ds:
        assert ds.cameras[0].topic == CAM1 and ds.cameras[1].topic == CAM0
        np.testing.assert_array_equal(ds.load_image(0, 3), frames[3][1][1])
        assert ds.cameras[0].calib is cams[0]
        assert ds.make_camera(0) is not None
    cams[1].resolution = (752, 480)
    with pytest.raises(RosbagError, match=r"small\.bag topic /cam0/image_raw: images are 64x48 but the "
                                          r"config's cam1 says 752x480"):
        RosbagDataset(path, cameras=cams)


def test_euroc_config_rostopics():
    from openvins_py.core.config import load_config
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts = load_config(CONFIG)
    assert camera_topics(opts.cameras[:2]) == {0: CAM0, 1: CAM1}


# ------------------------------------------------------------------------------ validation
def test_missing_and_wrong_topics(tmp_path):
    path, _, _ = _small(tmp_path)
    with pytest.raises(RosbagError, match=r"small\.bag: no IMU topic '/imu1'; the bag has: "
                                          r"/cam0/image_raw \(sensor_msgs/msg/Image, 6 msgs\), "
                                          r"/cam1/image_raw .*/imu0 \(sensor_msgs/msg/Imu, 300 msgs\)"):
        RosbagDataset(path, imu_topic="/imu1")
    with pytest.raises(RosbagError, match=r"no cam1 image topic '/cam9/image_raw'; the bag has: .*/imu0"):
        RosbagDataset(path, cam_topics={0: CAM0, 1: "/cam9/image_raw"})
    with pytest.raises(RosbagError, match=r"topic /cam0/image_raw: IMU topic has type "
                                          r"sensor_msgs/msg/Image, expected sensor_msgs/msg/Imu"):
        RosbagDataset(path, imu_topic=CAM0, cam_topics={0: CAM1})
    with pytest.raises(RosbagError, match="given as IMU and camera"):
        RosbagDataset(path, cam_topics={0: IMU})


def _set(imu, k, col=None, value=None, stamp=None):
    imu = [r.copy() for r in imu]
    if stamp is not None:        # re-stamped, recorded at the original time
        imu[k] = np.append(imu[k], imu[k][0] + IMU_LAG_NS)
        imu[k][0] = stamp
    if col is not None:
        imu[k][col] = value
    return imu


@pytest.mark.parametrize("ros", [1, 2])
@pytest.mark.parametrize("case, pattern", [
    ("dup_imu", r"topic /imu0: message 120 has a duplicated header stamp \d+ ns \(message 119"),
    ("back_imu", r"topic /imu0: message 120 has a decreasing header stamp"),
    ("nan_imu", r"topic /imu0 message 33 \(stamp \d+ ns\): NaN or infinite value"),
    ("inf_imu", r"topic /imu0 message 250 \(stamp \d+ ns\): NaN or infinite value .*\(2 such"),
    ("huge_accel", r"topic /imu0 message 70 \(stamp \d+ ns\): acceleration a_y = 1e\+30 m/s\^2 is beyond imu_max_accel"),
    ("gap_imu", r"topic /imu0 \(median period 0\.0050 s\) message:150: IMU gap of 0\.0550 s before the "
                r"reading at t=[0-9.]+ \(longer than imu_max_gap 0\.05 s"),
    ("dup_cam", r"topic /cam1/image_raw: message 3 has a duplicated header stamp"),
    ("zero_cam", r"topic /cam0/image_raw: message 1 has a duplicated header stamp 0 ns .*did not fill the header"),
])
def test_bad_stamps_and_values(tmp_path, ros, case, pattern):
    edit_imu = edit_frames = None
    if case == "dup_imu":
        edit_imu = lambda imu: _set(imu, 120, stamp=imu[119][0])   # noqa: E731
    elif case == "back_imu":                                       # recorded in order, stamped back
        edit_imu = lambda imu: _set(imu, 120, stamp=imu[119][0] - 1_000_000)   # noqa: E731
    elif case == "nan_imu":
        edit_imu = lambda imu: _set(imu, 33, col=2, value=np.nan)  # noqa: E731
    elif case == "inf_imu":
        edit_imu = lambda imu: _set(_set(imu, 250, col=6, value=np.inf), 260, col=4, value=-np.inf)  # noqa: E731
    elif case == "huge_accel":                                     # one corrupt sample
        edit_imu = lambda imu: _set(imu, 70, col=5, value=1e30)    # noqa: E731
    elif case == "gap_imu":
        edit_imu = lambda imu: imu[:150] + imu[160:]               # noqa: E731
    elif case == "dup_cam":                  # cam1's 4th image carries the 3rd one's stamp
        def edit_frames(frames):
            out = [(t, list(imgs)) for t, imgs in frames]
            out[3][1][1] = None
            return out + [(frames[2][0], [None, frames[3][1][1]])]
    elif case == "zero_cam":                 # header stamps never filled
        def edit_frames(frames):
            return [(0, [imgs[0], None]) for _, imgs in frames[:3]] + frames[3:]
    path, _, _ = _small(tmp_path, ros, edit_imu=edit_imu, edit_frames=edit_frames)
    with pytest.raises(RosbagError, match=pattern) as info:   # the gap case: over imu_max_gap
        RosbagDataset(path, cam_topics={0: CAM0, 1: CAM1}, imu_max_gap=0.05)
    assert str(path) in str(info.value)


def test_gap_factor_and_nominal_rate(tmp_path):
    path, _, _ = _small(tmp_path, edit_imu=lambda imu: imu[:150] + imu[160:])
    with RosbagDataset(path, gap_factor=20.0) as ds:          # 11 periods < 20: no gap
        assert ds.imu.shape[0] == 290 and ds.imu_gaps == []
    # 0.055 s > 20 nominal periods of 400 Hz: a gap, propagated through up to imu_max_gap
    with RosbagDataset(path, gap_factor=20.0, imu_rate_hz=400.0) as ds:
        assert len(ds.imu_gaps) == 1 and abs(ds.imu_gaps[0][1] - 0.055) < 1e-9
    with pytest.raises(RosbagError, match=r"nominal period 0\.0025 s\) message:150: IMU gap of 0\.0550 s"):
        RosbagDataset(path, gap_factor=20.0, imu_rate_hz=400.0, imu_max_gap=0.01)


def test_not_a_bag_and_missing_rosbags(tmp_path, monkeypatch):
    with pytest.raises(RosbagError, match=r"missing bag: .*nothing\.bag"):
        RosbagDataset(tmp_path / "nothing.bag")
    (tmp_path / "folder").mkdir()
    with pytest.raises(RosbagError, match=r"folder: not a ROS bag .*metadata\.yaml"):
        RosbagDataset(tmp_path / "folder")
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V1.0\nnot really")
    with pytest.raises(RosbagError, match=r"junk\.bag: cannot open the bag"):
        RosbagDataset(tmp_path / "junk.bag")
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)    # import fails as if absent
    with pytest.raises(RosbagError, match=r"optional package 'rosbags'.*pip install rosbags"):
        RosbagDataset(tmp_path / "nothing.bag")


def test_pickle_reopens(bags, source):
    import pickle
    ds = RosbagDataset(bags[2])
    ds.load_image(0, 1)
    copy = pickle.loads(pickle.dumps(ds))
    ds.close()
    np.testing.assert_array_equal(copy.load_image(0, 5), source["frames"][5][1][0])
    copy.close()


# ------------------------------------------------------------------------------ ground truth
@pytest.mark.skipif(not HAVE_EUROC, reason="workspace EuRoC snippet not available")
def test_groundtruth_file_or_folder(tmp_path):
    gt_dir = EUROC / "mav0" / "state_groundtruth_estimate0"
    a, b, c = load_groundtruth(gt_dir / "data.csv"), load_groundtruth(gt_dir), load_groundtruth(EUROC)
    ref = np.loadtxt(gt_dir / "data.csv", delimiter=",", skiprows=1, max_rows=50)
    ref_ns = np.loadtxt(gt_dir / "data.csv", delimiter=",", skiprows=1, max_rows=50, usecols=0, dtype=np.int64)
    np.testing.assert_array_equal(a.timestamps_ns[:50], ref_ns)
    np.testing.assert_allclose(a.p[:50], ref[:, 1:4], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(a.q_wxyz, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(a.ba[:50], ref[:, 14:17], atol=1e-12)
    assert len(a) == len(b) == len(c)
    tum = tmp_path / "traj.csv"
    tum.write_text("1,0,0,0,0,0,0,1\n")
    with pytest.raises(EurocError, match=r"traj\.csv:1: expected 17 comma-separated values"):
        load_groundtruth(tum)
    with pytest.raises(RosbagError, match="no data.csv"):
        load_groundtruth(tmp_path)


# ------------------------------------------------------------------------------ end to end
@pytest.mark.skipif(not HAVE_EUROC, reason="workspace EuRoC snippet not available")
def test_run_euroc_on_the_bag_equals_the_folder_run(bags, tmp_path, capsys):
    """The EuRoC runner on the bag (ground-truth start from --gt) gives exactly the estimate of
    the run on the ASL folder: same images, same IMU, same stamps."""
    from openvins_py.cli.run_euroc import main
    gt = EUROC / "mav0" / "state_groundtruth_estimate0"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc_dir = main([str(CONFIG), str(EUROC), "--out", str(tmp_path / "dir"), "--end", "0.9"])
        rc_bag = main([str(CONFIG), "--bag", str(bags[1]), "--gt", str(gt), "--out", str(tmp_path / "bag"),
                       "--end", "0.9", "--json", str(tmp_path / "bag.json")])
    printed = capsys.readouterr()
    assert rc_dir == 0 and rc_bag == 0, printed.err
    summary = json.loads((tmp_path / "bag.json").read_text())
    assert summary["frames"] == 19 and summary["stereo"] and summary["has_groundtruth"]
    for name in ("estimate.txt", "groundtruth.txt", "state_estimate.txt"):
        a = np.loadtxt(tmp_path / "bag" / name, comments="#", ndmin=2)
        b = np.loadtxt(tmp_path / "dir" / name, comments="#", ndmin=2)
        assert a.shape == b.shape and a.shape[0] == 19, name
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=name)
    est = np.loadtxt(tmp_path / "bag" / "estimate.txt", comments="#", ndmin=2)
    gtr = np.loadtxt(tmp_path / "bag" / "groundtruth.txt", comments="#", ndmin=2)
    assert np.abs(est[:, 1:4] - gtr[:, 1:4]).max() < 0.03      # at rest: the estimate holds


@pytest.mark.skipif(not HAVE_EUROC, reason="needs the EuRoC-sized images of the workspace snippet")
def test_run_euroc_bag_argument_errors(bags, tmp_path, capsys):
    from openvins_py.cli.run_euroc import main
    cases = [
        ([str(CONFIG)], "give either EUROC_DIR or --bag"),
        ([str(CONFIG), str(tmp_path), "--bag", str(bags[1])], "give either EUROC_DIR or --bag"),
        ([str(CONFIG), str(tmp_path), "--gt", str(tmp_path)], "go with --bag"),
        ([str(CONFIG), "--bag", str(bags[1])], "a bag has no ground truth: --init groundtruth needs --gt"),
        ([str(CONFIG), "--bag", str(bags[1]), "--cam-topic", "cam0=/x"], "--cam-topic expects K=TOPIC"),
        ([str(CONFIG), "--bag", str(bags[1]), "--cam-topic", "1=/cam9", "--init", "auto"],
         "no cam1 image topic '/cam9'"),
        ([str(CONFIG), "--bag", str(bags[1]), "--imu-topic", "/imu9", "--init", "auto"], "no IMU topic '/imu9'"),
    ]
    for argv, msg in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rc = main(argv + ["--out", str(tmp_path / "out")])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err, (argv, err)


@pytest.mark.skipif(not HAVE_EUROC, reason="needs the EuRoC-sized images of the workspace snippet")
def test_euroc_table_runs_a_bag_with_its_groundtruth(bags, tmp_path, capsys):
    """make euroc-table finds NAME.bag with NAME.csv beside it and runs it like a folder."""
    from openvins_py.experiments.euroc_table import main
    root = tmp_path / "euroc"
    root.mkdir()
    (root / "V1_01_easy.bag").symlink_to(bags[1])
    (root / "V1_01_easy.csv").symlink_to(EUROC / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    out = tmp_path / "table"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main([str(root), "--mode", "mono", "--init", "groundtruth", "--workers", "1",
                   "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr()
    row = json.loads((out / "table.json").read_text())["rows"][0]
    assert row["sequence"] == "V1_01_easy" and row["status"] == "ok"
    assert row["frames"] > 10 and 0 <= row["ate_posyaw"]["pos"] < 0.1
