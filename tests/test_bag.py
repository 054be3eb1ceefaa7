"""``detect --bag``: ROS 1 and ROS 2 (sqlite3, mcap) bags written here with rosbags' writers.

A frame read from a bag must give exactly the detection of the same frame as ``.npy``
with the same intrinsics.
"""

from __future__ import annotations

import json
import re
import shutil

import cv2
import numpy as np
import pytest

from fakes.image_transport import compressed_color, compressed_depth

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from skelgrasp import Intrinsics, Stream, detect, load_intrinsics  # noqa: E402
from skelgrasp.cli import main  # noqa: E402
from skelgrasp.core.errors import InputError  # noqa: E402
from skelgrasp.io.bag import depth_from_image, read_bag  # noqa: E402
from skelgrasp.synthetic import NoiseModel, SceneObject, render_scene  # noqa: E402

KINDS = ("ros1", "sqlite3", "mcap")
DEPTH = "/camera/depth/image_raw"
INFO = "/camera/depth/camera_info"
COLOR = "/camera/color/image_raw"
SMALL = Intrinsics(160.0, 160.0, 79.5, 59.5, 160, 120)


def _image(ts, depth_or_color: np.ndarray, encoding: str, stamp_ns: int, ros1: bool):
    t = ts.types
    arr = np.ascontiguousarray(depth_or_color)
    height, width = arr.shape[:2]
    header = _header(ts, stamp_ns, ros1)
    return t["sensor_msgs/msg/Image"](
        header=header, height=height, width=width, encoding=encoding, is_bigendian=0,
        step=arr.strides[0], data=arr.view(np.uint8).reshape(-1),
    )  # fmt: skip


def _header(ts, stamp_ns: int, ros1: bool):
    t = ts.types
    stamp = t["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )
    if ros1:
        return t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="camera")
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id="camera")


def _camera_info(ts, intr: Intrinsics, stamp_ns: int, ros1: bool):
    t = ts.types
    k = np.array([intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1], dtype=np.float64)
    p = np.array([intr.fx, 0, intr.cx, 0, 0, intr.fy, intr.cy, 0, 0, 0, 1, 0], dtype=np.float64)
    roi = t["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    mats = {"D": np.zeros(5), "K": k, "R": np.eye(3).reshape(-1), "P": p}
    if not ros1:
        mats = {name.lower(): value for name, value in mats.items()}
    return t["sensor_msgs/msg/CameraInfo"](
        header=_header(ts, stamp_ns, ros1), height=intr.height, width=intr.width,
        distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **mats,
    )  # fmt: skip


def _compressed(ts, fmt: str, data: bytes, stamp_ns: int, ros1: bool):
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=_header(ts, stamp_ns, ros1), format=fmt,
        data=np.frombuffer(data, dtype=np.uint8),
    )  # fmt: skip


def _store(kind: str):
    return get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)


def write_messages(path, kind, records, *, typestore=None):
    """Write ``records`` ``(topic, log_ns, msg)`` in order; a ``msg`` given as
    ``(msgtype, bytes)`` is written as those bytes (a corrupt message). Returns the
    bag's path."""
    ros1 = kind == "ros1"
    ts = typestore or _store(kind)
    if ros1:
        path = path.with_suffix(".bag")
        writer = Writer1(path)
    else:
        storage = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=storage)
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    with writer:
        conns = {}
        for topic, log_ns, msg in records:
            msgtype = msg[0] if isinstance(msg, tuple) else msg.__msgtype__
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            raw = msg[1] if isinstance(msg, tuple) else serialize(msg, msgtype)
            writer.write(conns[topic], log_ns, raw)
    return path


def write_bag(path, kind, frames, intr, *, encoding="32FC1", colors=None, extra_images=(),
              depth_topic=DEPTH, codec=None, color_codec=None, corrupt=None):  # fmt: skip
    """Write ``frames`` (depth arrays) with a CameraInfo each; returns the bag's path.

    ``extra_images``: ``(topic, array, encoding)`` written before the depth topic.
    ``codec``: ``png`` or ``rvl`` writes compressedDepth ``CompressedImage`` messages
    (the frames as ``encoding`` wants them: uint16 units or float32 metres);
    ``color_codec``: ``jpeg`` or ``png`` writes compressed colour. ``corrupt``: frame
    index -> ``"message"`` (bytes that do not deserialize) or ``"payload"`` (a message
    whose compressed image is cut short).
    """
    ros1 = kind == "ros1"
    ts = _store(kind)
    records = []
    for topic, arr, enc in extra_images:
        records.append((topic, 1_000_000_000, _image(ts, arr, enc, 1_000_000_000, ros1)))
    for i, depth in enumerate(frames):
        stamp = 1_000_000_000 + i * 100_000_000
        records.append((INFO, stamp, _camera_info(ts, intr, stamp, ros1)))
        damage = (corrupt or {}).get(i)
        if codec is None:
            msg = _image(ts, depth, encoding, stamp, ros1)
        else:
            fmt, data = compressed_depth(depth, encoding, codec=codec)
            msg = _compressed(ts, fmt, data[:200] if damage == "payload" else data, stamp, ros1)
        if damage == "message":
            msg = (msg.__msgtype__, bytes(range(7)))
        records.append((depth_topic, stamp + 1000, msg))
        if colors is not None:
            if color_codec is None:
                cmsg = _image(ts, colors[i], "bgr8", stamp, ros1)
            else:
                cmsg = _compressed(ts, *compressed_color(colors[i], codec=color_codec), stamp,
                                   ros1)  # fmt: skip
            records.append((COLOR if color_codec is None else COLOR + "/compressed",
                            stamp + 2000, cmsg))  # fmt: skip
    return write_messages(path, kind, records, typestore=ts)


def _scene(seed: int):
    """A tiny scene with two objects and seeded depth noise, 160x120, different per seed."""
    objects = [
        SceneObject("box", -0.05 + 0.01 * seed, 0.0, 0.3 * seed, (0.08, 0.04, 0.05)),
        SceneObject("cylinder", 0.07, 0.03, 0.0, (0.05, 0.05, 0.06)),
    ]
    return render_scene(objects, intrinsics=SMALL, camera_height_m=0.6,
                        noise=NoiseModel(), seed=seed)  # fmt: skip


@pytest.fixture(scope="module")
def scenes():
    return [_scene(seed) for seed in range(3)]


def _without_timing(doc):
    return {k: v for k, v in doc.items() if k != "timing_ms"}


# -- the reader ------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_frames_round_trip_exactly(tmp_path, scenes, kind):
    depths = [s.depth for s in scenes]
    bag = write_bag(tmp_path / "b", kind, depths, SMALL)
    frames = list(read_bag(bag, index=None))
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.stamp_ns for f in frames] == [1_000_000_000, 1_100_000_000, 1_200_000_000]
    for frame, depth in zip(frames, depths):
        assert frame.intrinsics == SMALL
        np.testing.assert_array_equal(frame.depth_m, depth)
        assert frame.depth_m.dtype == np.float32 and frame.color is None
    (second,) = read_bag(bag, index=1)
    np.testing.assert_array_equal(second.depth_m, depths[1])


@pytest.mark.parametrize("kind", KINDS)
def test_16uc1_millimetres_equal_an_integer_npy(tmp_path, scenes, kind):
    mm = np.round(scenes[0].depth * 1000).astype(np.uint16)
    bag = write_bag(tmp_path / "b", kind, [mm], SMALL, encoding="16UC1")
    np.save(tmp_path / "mm.npy", mm)
    from skelgrasp.io.files import load_depth

    (frame,) = read_bag(bag)
    np.testing.assert_array_equal(frame.depth_m, load_depth(tmp_path / "mm.npy"))
    assert frame.depth_m[0, 0] == np.float32(mm[0, 0]) * np.float32(0.001)


def test_pixel_decoding_handles_row_padding_and_big_endian():
    class Msg:
        encoding, is_bigendian, height, width = "16UC1", 1, 2, 3
        step = 8  # 6 bytes of pixels + 2 bytes of padding per row
        data = np.array([0, 1, 0, 2, 0, 3, 9, 9, 1, 0, 0, 0, 0, 5, 9, 9], dtype=np.uint8)

    depth = depth_from_image(Msg, depth_scale=0.5)
    np.testing.assert_array_equal(depth, [[0.5, 1.0, 1.5], [128.0, 0.0, 2.5]])


def test_colour_topic_gives_the_nearest_colour_frame(tmp_path, scenes):
    colors = [np.full((120, 160, 3), 40 * (i + 1), dtype=np.uint8) for i in range(3)]
    colors[2][0, 0] = (1, 2, 3)
    bag = write_bag(tmp_path / "b", "mcap", [s.depth for s in scenes], SMALL, colors=colors)
    frames = list(read_bag(bag, color_topic=COLOR, index=None))
    assert [int(f.color[5, 5, 0]) for f in frames] == [40, 80, 120]
    assert tuple(frames[2].color[0, 0]) == (1, 2, 3)  # bgr8 kept as BGR


def test_default_topic_skips_non_depth_images(tmp_path, scenes):
    ir = np.zeros((120, 160), dtype=np.uint8)
    bag = write_bag(tmp_path / "b", "ros1", [scenes[0].depth], SMALL,
                    extra_images=[("/camera/aaa_ir/image_raw", ir, "mono8")])  # fmt: skip
    (frame,) = read_bag(bag)
    np.testing.assert_array_equal(frame.depth_m, scenes[0].depth)


def test_ros2_bag_accepts_the_storage_file(tmp_path, scenes):
    bag = write_bag(tmp_path / "b", "sqlite3", [scenes[0].depth], SMALL)
    (db3,) = bag.glob("*.db3")
    (frame,) = read_bag(db3)
    np.testing.assert_array_equal(frame.depth_m, scenes[0].depth)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"index": 3}, "frame index 3 is out of range: '/camera/depth/image_raw' has 3 frames"),
        ({"depth_topic": "/nope"}, "--depth-topic '/nope' is not in the bag"),
        ({"depth_topic": INFO}, "holds sensor_msgs/msg/CameraInfo, not sensor_msgs/Image or "),
        ({"info_topic": "/x/camera_info"}, "--info-topic '/x/camera_info' is not in the bag"),
    ],
)
def test_bad_topic_or_index(tmp_path, scenes, kwargs, message):
    bag = write_bag(tmp_path / "b", "ros1", [s.depth for s in scenes], SMALL)
    with pytest.raises(InputError, match=re.escape(message)):
        list(read_bag(bag, **kwargs))


# -- the command line ------------------------------------------------------------------


def _error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


@pytest.mark.parametrize("kind", KINDS)
def test_cli_bag_equals_npy(tmp_path, scenes, kind, capsys):
    bag = write_bag(tmp_path / "b", kind, [s.depth for s in scenes], SMALL)
    np.save(tmp_path / "d.npy", scenes[1].depth)
    (tmp_path / "cam.json").write_text(json.dumps(SMALL.to_dict()))
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["detect", "--bag", str(bag), "--index", "1", "--json", str(a)]) == 0
    assert main(["detect", "--depth", str(tmp_path / "d.npy"), "--intrinsics",
                 str(tmp_path / "cam.json"), "--json", str(b)]) == 0  # fmt: skip
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert da["grasps"], "the synthetic scene must have a grasp"
    assert _without_timing(da) == _without_timing(db)
    bag_line, npy_line = capsys.readouterr().out.splitlines()
    assert bag_line.startswith("frame 1 @ 1.100 s: grasp on object")
    assert bag_line.split(": ", 1)[1].rsplit(",", 1)[0] == npy_line.rsplit(",", 1)[0]


def test_cli_bag_with_workspace_mask_equals_npy(tmp_path, scenes):
    bag = write_bag(tmp_path / "b", "mcap", [s.depth for s in scenes], SMALL)
    np.save(tmp_path / "d.npy", scenes[0].depth)
    (tmp_path / "cam.json").write_text(json.dumps(SMALL.to_dict()))
    mask = np.zeros((120, 160), np.uint8)
    mask[:, 70:] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    argv = ["--workspace-mask", str(tmp_path / "mask.png")]
    assert main(["detect", "--bag", str(bag), "--json", str(a), *argv]) == 0
    assert main(["detect", "--depth", str(tmp_path / "d.npy"), "--intrinsics",
                 str(tmp_path / "cam.json"), "--json", str(b), *argv]) == 0  # fmt: skip
    assert _without_timing(json.loads(a.read_text())) == _without_timing(json.loads(b.read_text()))
    unmasked = tmp_path / "c.json"
    assert main(["detect", "--bag", str(bag), "--json", str(unmasked)]) == 0
    assert json.loads(unmasked.read_text())["grasps"] != json.loads(a.read_text())["grasps"]


@pytest.mark.parametrize("kind", KINDS)
def test_cli_all_writes_json_lines(tmp_path, scenes, kind, capsys):
    bag = write_bag(tmp_path / "b", kind, [s.depth for s in scenes], SMALL)
    out = tmp_path / "all.jsonl"
    assert main(["detect", "--bag", str(bag), "--all", "--json", str(out)]) == 0
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [d["index"] for d in lines] == [0, 1, 2]
    assert [d["stamp_ns"] for d in lines] == [1_000_000_000, 1_100_000_000, 1_200_000_000]
    # The frames go through one Stream: the first fits the support, the others keep it
    # while they agree with it.
    stream = Stream()
    for doc, scene in zip(lines, scenes):
        want = stream.detect(scene.depth, SMALL).to_dict(version="x")
        assert doc["grasps"] == want["grasps"] and doc["objects"] == want["objects"]
        assert doc["support"] == want["support"]
    assert lines[0]["grasps"] == detect(scenes[0].depth, SMALL).to_dict(version="x")["grasps"]
    assert [d["support"]["kept"] for d in lines] == [False, True, True]
    assert not list(tmp_path.glob(".*.tmp"))
    assert "3 frames in" in capsys.readouterr().out


def test_cli_all_keeps_going_past_a_bad_frame(tmp_path, scenes, capsys):
    blank = np.zeros_like(scenes[0].depth)
    bag = write_bag(tmp_path / "b", "ros1", [scenes[0].depth, blank, scenes[1].depth], SMALL)
    out = tmp_path / "all.jsonl"
    assert main(["detect", "--bag", str(bag), "--all", "--json", str(out)]) == 1
    captured = capsys.readouterr()
    (err,) = captured.err.strip().splitlines()
    assert err.startswith("frame 1 @ 1.100 s: error: depth has no valid pixel")
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [d["index"] for d in lines] == [0, 1, 2]
    assert lines[1] == {"index": 1, "stamp_ns": 1_100_000_000, "error": err.split("error: ", 1)[1]}
    assert lines[0]["grasps"] and lines[2]["grasps"]
    assert "3 frames in" in captured.out and "1 could not be used" in captured.out
    assert not list(tmp_path.glob(".*.tmp"))
    # one frame, chosen by --index, is one error line as any bad input is
    assert main(["detect", "--bag", str(bag), "--index", "1"]) == 2
    assert "no valid pixel" in _error_line(capsys)


def test_cli_bag_errors(tmp_path, scenes, capsys):
    bag = write_bag(tmp_path / "b", "ros1", [scenes[0].depth], SMALL)
    corrupt = tmp_path / "corrupt.bag"
    corrupt.write_bytes(bag.read_bytes()[:300])
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"not a bag at all\n" * 10)
    ros2 = write_bag(tmp_path / "r2", "mcap", [scenes[0].depth], SMALL)
    broken2 = tmp_path / "broken2"
    shutil.copytree(ros2, broken2)
    for mcap in broken2.glob("*.mcap"):
        mcap.write_bytes(mcap.read_bytes()[:200])
    cases = [
        (["--bag", str(tmp_path / "missing.bag")], "does not exist"),
        (["--bag", str(bag), "--index", "5"], "out of range"),
        (["--bag", str(bag), "--depth-topic", "/x"], "is not in the bag"),
        (["--bag", str(corrupt)], "cannot read bag"),
        (["--bag", str(garbage)], "cannot read bag"),
        (["--bag", str(broken2)], "cannot read bag"),
        (["--bag", str(bag), "--index", "-1"], "--index must be >= 0"),
        (["--bag", str(bag), "--all", "--viz", str(tmp_path / "v.png")], "--viz draws one"),
        (["--bag", str(bag), "--intrinsics", "x.json"], "bring their own intrinsics"),
        (["--bag", str(bag), "--json", str(tmp_path / "no" / "x.json")], "does not exist"),
        (["--bag", str(bag), "--depth-scale", "0"], "positive"),
    ]
    for argv, message in cases:
        assert main(["detect", *argv]) == 2, argv
        line = _error_line(capsys)
        assert message in line, (argv, line)
    assert not list(tmp_path.glob("**/.*.tmp"))


def test_cli_unsupported_depth_encoding(tmp_path, scenes, capsys):
    bag = write_bag(tmp_path / "b", "sqlite3", [np.zeros((120, 160), np.uint8)], SMALL,
                    encoding="mono8")  # fmt: skip
    assert main(["detect", "--bag", str(bag)]) == 2
    assert "the bag has no depth image topic" in _error_line(capsys)
    assert main(["detect", "--bag", str(bag), "--depth-topic", DEPTH]) == 2
    assert "encoding 'mono8' is not supported" in _error_line(capsys)


def test_cli_viz_with_colour(tmp_path, scenes):
    colors = [s.color for s in scenes]
    bag = write_bag(tmp_path / "b", "ros1", [s.depth for s in scenes], SMALL, colors=colors)
    viz = tmp_path / "v.png"
    argv = ["detect", "--bag", str(bag), "--color-topic", COLOR, "--viz", str(viz)]
    assert main(argv) == 0
    np.save(tmp_path / "d.npy", scenes[0].depth)
    cv2.imwrite(str(tmp_path / "c.png"), colors[0])
    (tmp_path / "cam.json").write_text(json.dumps(SMALL.to_dict()))
    want = tmp_path / "w.png"
    assert main(["detect", "--depth", str(tmp_path / "d.npy"), "--intrinsics",
                 str(tmp_path / "cam.json"), "--color", str(tmp_path / "c.png"),
                 "--viz", str(want)]) == 0  # fmt: skip
    np.testing.assert_array_equal(cv2.imread(str(viz)), cv2.imread(str(want)))


# -- shared real frames ----------------------------------------------------------------

REAL = [
    ("gqcnn_phoxi/depth_0.npy", "gqcnn_phoxi/phoxi.intr"),
    ("gqcnn_primesense/single_object/depth_0.npy", "gqcnn_primesense/primesense.intr"),
]


@pytest.mark.data
@pytest.mark.parametrize(("kind", "frame"), [(k, f) for k in KINDS for f in REAL])
def test_real_frames_bag_equals_npy(tmp_path, shared_data, kind, frame, capsys):
    depth_path, intr_path = shared_data / frame[0], shared_data / frame[1]
    intr = load_intrinsics(intr_path)
    depth = np.load(depth_path)[:, :, 0]
    bag = write_bag(tmp_path / "real", kind, [depth], intr)
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["detect", "--bag", str(bag), "--json", str(a)]) == 0
    assert main(["detect", "--depth", str(depth_path), "--intrinsics", str(intr_path),
                 "--json", str(b)]) == 0  # fmt: skip
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert da["grasps"] and _without_timing(da) == _without_timing(db)
    lines = capsys.readouterr().out.splitlines()
    bag_line, npy_line = lines[0].split(": ", 1)[1], lines[1]
    assert bag_line.rsplit(",", 1)[0] == npy_line.rsplit(",", 1)[0]  # all but the time


@pytest.mark.parametrize("kind", KINDS)
def test_damaged_bags_never_raise(tmp_path, scenes, kind, capsys):
    """Truncated or byte-flipped bags: a result, or exactly one ``error:`` line."""
    rng = np.random.default_rng(0)
    bag = write_bag(tmp_path / "src", kind, [s.depth for s in scenes[:2]], SMALL)
    src = bag if kind == "ros1" else next(bag.glob("*.mcap" if kind == "mcap" else "*.db3"))
    data = src.read_bytes()
    for trial in range(8):
        damaged = np.frombuffer(data, dtype=np.uint8).copy()
        if trial % 2:
            damaged[rng.integers(len(data), size=20)] = rng.integers(256, size=20)
        else:
            damaged = damaged[: rng.integers(len(data))]
        if kind == "ros1":
            target = arg = tmp_path / f"t{trial}.bag"
        else:
            arg = tmp_path / f"t{trial}"
            shutil.copytree(bag, arg)
            target = arg / src.name
        target.write_bytes(damaged.tobytes())
        rc = main(["detect", "--bag", str(arg), "--all"])
        err = capsys.readouterr().err
        assert rc in (0, 2) and "Traceback" not in err
        if rc == 2:
            _error_line_of(err)


def _error_line_of(err: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err


# -- compressed images -----------------------------------------------------------------

COMPRESSED_DEPTH = DEPTH + "/compressedDepth"


def _mm(depth: np.ndarray) -> np.ndarray:
    return np.round(np.nan_to_num(depth) * 1000).astype(np.uint16)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("codec", ["png", "rvl"])
def test_compressed_depth_equals_the_raw_16uc1_frames(tmp_path, scenes, kind, codec):
    mm = [_mm(s.depth) for s in scenes]
    raw = write_bag(tmp_path / "raw", kind, mm, SMALL, encoding="16UC1")
    packed = write_bag(tmp_path / "packed", kind, mm, SMALL, encoding="16UC1", codec=codec,
                       depth_topic=COMPRESSED_DEPTH)  # fmt: skip
    # chosen by default (no raw depth topic), its CameraInfo found beside the base topic
    want, got = list(read_bag(raw, index=None)), list(read_bag(packed, index=None))
    assert [f.stamp_ns for f in got] == [f.stamp_ns for f in want]
    for a, b in zip(got, want):
        assert a.intrinsics == b.intrinsics
        np.testing.assert_array_equal(a.depth_m, b.depth_m)


def test_raw_depth_is_preferred_and_compressed_can_be_named(tmp_path, scenes):
    mm = _mm(scenes[0].depth)
    ts, stamp = _store("ros1"), 1_000_000_000
    other = _mm(scenes[1].depth)
    records = [
        (INFO, stamp, _camera_info(ts, SMALL, stamp, True)),
        (COMPRESSED_DEPTH, stamp, _compressed(ts, *compressed_depth(other, "16UC1"), stamp, True)),
        (DEPTH, stamp, _image(ts, mm, "16UC1", stamp, True)),
    ]
    bag = write_messages(tmp_path / "b", "ros1", records, typestore=ts)
    (frame,) = read_bag(bag)
    np.testing.assert_array_equal(frame.depth_m, mm * np.float32(0.001))
    (frame,) = read_bag(bag, depth_topic=COMPRESSED_DEPTH)
    np.testing.assert_array_equal(frame.depth_m, other * np.float32(0.001))


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_quantized_32fc1_is_within_its_quantization(tmp_path, scenes, kind):
    depths = [s.depth for s in scenes]
    bag = write_bag(tmp_path / "b", kind, depths, SMALL, encoding="32FC1", codec="png",
                    depth_topic=COMPRESSED_DEPTH)  # fmt: skip
    for frame, depth in zip(read_bag(bag, index=None), depths):
        valid = depth > 0
        np.testing.assert_array_equal(frame.depth_m > 0, valid)
        step = depth[valid].astype(np.float64) ** 2 / (100.0 * 101.0)
        assert np.all(np.abs(frame.depth_m[valid] - depth[valid]) <= 1.01 * step + 1e-7)


@pytest.mark.parametrize("color_codec", ["png", "jpeg"])
def test_compressed_colour(tmp_path, scenes, color_codec):
    colors = [s.color for s in scenes]
    bag = write_bag(tmp_path / "b", "sqlite3", [s.depth for s in scenes], SMALL,
                    colors=colors, color_codec=color_codec)  # fmt: skip
    frames = list(read_bag(bag, color_topic=COLOR + "/compressed", index=None))
    for frame, color in zip(frames, colors):
        if color_codec == "png":
            np.testing.assert_array_equal(frame.color, color)
        else:
            assert np.abs(frame.color.astype(int) - color).mean() < 8


def test_colour_of_another_size_is_resized_as_a_file_would_be(tmp_path, scenes):
    big = [cv2.resize(s.color, (320, 240), interpolation=cv2.INTER_NEAREST) for s in scenes]
    bag = write_bag(tmp_path / "b", "ros1", [s.depth for s in scenes], SMALL, colors=big)
    (frame,) = read_bag(bag, color_topic=COLOR)
    from skelgrasp.io.files import fit_color

    np.testing.assert_array_equal(frame.color, fit_color(big[0], (120, 160)))


def test_cli_all_on_twenty_frames_with_two_corrupt_messages(tmp_path, capsys):
    frames = [_mm(_scene(seed % 3).depth) for seed in range(20)]
    bag = write_bag(tmp_path / "b", "ros1", frames, SMALL, encoding="16UC1", codec="png",
                    depth_topic=COMPRESSED_DEPTH, corrupt={4: "message", 11: "payload"})
    out = tmp_path / "all.jsonl"
    rc = main(["detect", "--bag", str(bag), "--all", "--json", str(out)])
    captured = capsys.readouterr()
    assert rc == 1
    errors = captured.err.strip().splitlines()
    assert len(errors) == 2
    assert errors[0].startswith("frame 4: error: cannot decode the message")
    assert errors[1].startswith("frame 11 @ 2.100 s: error: the compressedDepth PNG is corrupt")
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [d["index"] for d in lines] == list(range(20))
    assert [d["index"] for d in lines if "error" in d] == [4, 11]
    stream = Stream()  # --all's frames go through one
    for d in lines:
        if "error" not in d:
            det = stream.detect(frames[d["index"]] * np.float32(0.001), SMALL)
            assert d["grasps"] == det.to_dict(version="x")["grasps"]
    assert "20 frames in" in captured.out and "2 could not be used" in captured.out


# -- RealSense Viewer recordings -------------------------------------------------------

RS_DEPTH = "/device_0/sensor_0/Depth_0/image/data"
RS_INFO = "/device_0/sensor_0/Depth_0/info/camera_info"
RS_UNIT = "/device_0/sensor_0/option/Depth Units/value"
RS_COLOR = "/device_0/sensor_1/Color_0/image/data"
_STREAM_INFO = "uint32 fps\nstring encoding\nbool is_recommended\n"


def write_realsense_bag(path, frames_units, intr, *, unit_m: float | None, colors=None):
    """A ROS 1 bag in librealsense's layout, as the RealSense Viewer records it."""
    from rosbags.typesys import get_types_from_msg

    ts = _store("ros1")
    ts.register(get_types_from_msg(_STREAM_INFO, "realsense_msgs/msg/StreamInfo"))
    t = ts.types
    start = 1_000_000_000
    records = [
        ("/file_version", start, t["std_msgs/msg/UInt32"](data=3)),
        ("/device_0/info", start, t["diagnostic_msgs/msg/KeyValue"](key="Name",
                                                                    value="Intel RealSense D435")),
        ("/device_0/sensor_0/Depth_0/info", start,
         t["realsense_msgs/msg/StreamInfo"](fps=30, encoding="mono16", is_recommended=True)),
        (RS_INFO, start, _camera_info(ts, intr, start, True)),
    ]  # fmt: skip
    if unit_m is not None:
        records.append((RS_UNIT, start, t["std_msgs/msg/Float32"](data=unit_m)))
    for i, units in enumerate(frames_units):
        stamp = start + i * 33_000_000
        records.append((RS_DEPTH, stamp, _image(ts, units, "mono16", stamp, True)))
        if colors is not None:
            records.append((RS_COLOR, stamp + 10, _image(ts, colors[i], "rgb8", stamp, True)))
    return write_messages(path, "ros1", records, typestore=ts)


def test_realsense_viewer_layout(tmp_path, scenes):
    units = [np.round(s.depth / 0.0001).astype(np.uint16) for s in scenes]  # 0.1 mm units
    bag = write_realsense_bag(tmp_path / "rs", units, SMALL, unit_m=0.0001)
    frames = list(read_bag(bag, index=None))
    assert len(frames) == 3 and frames[0].intrinsics == SMALL
    for frame, u in zip(frames, units):
        np.testing.assert_array_equal(frame.depth_m, u.astype(np.float32) * np.float32(0.0001))
    # --depth-scale overrides the recording's unit; without a unit option, millimetres
    (frame,) = read_bag(bag, depth_scale=0.001)
    np.testing.assert_array_equal(frame.depth_m, units[0].astype(np.float32) * np.float32(0.001))
    plain = write_realsense_bag(tmp_path / "plain", units[:1], SMALL, unit_m=None)
    (frame,) = read_bag(plain)
    np.testing.assert_array_equal(frame.depth_m, units[0].astype(np.float32) * np.float32(0.001))


def test_realsense_viewer_colour_is_rgb(tmp_path, scenes):
    units = [_mm(s.depth) for s in scenes]
    rgb = [s.color[:, :, ::-1].copy() for s in scenes]
    bag = write_realsense_bag(tmp_path / "rs", units, SMALL, unit_m=0.001, colors=rgb)
    (frame,) = read_bag(bag, color_topic=RS_COLOR)
    np.testing.assert_array_equal(frame.color, scenes[0].color)  # BGR again


@pytest.mark.data
def test_real_frame_through_every_bag_format(tmp_path, shared_data, capsys):
    """A shared Primesense frame as a compressedDepth bag (ROS 1 and ROS 2, PNG and RVL),
    quantized 32-bit, and a RealSense Viewer recording: the grasp of ``--depth``."""
    root = shared_data / "gqcnn_primesense"
    intr = load_intrinsics(root / "primesense.intr")
    depth = np.load(root / "clutter" / "depth_0.npy")[:, :, 0]
    mm = _mm(depth)
    np.save(tmp_path / "mm.npy", mm)

    def grasp(argv):
        out = tmp_path / "out.json"
        assert main(["detect", *argv, "--json", str(out)]) == 0
        doc = _without_timing(json.loads(out.read_text()))
        capsys.readouterr()
        return doc

    want = grasp(["--depth", str(tmp_path / "mm.npy"), "--intrinsics",
                  str(root / "primesense.intr")])  # fmt: skip
    assert want["grasps"]
    for kind, codec in [("ros1", "png"), ("mcap", "png"), ("sqlite3", "rvl")]:
        bag = write_bag(tmp_path / f"{kind}-{codec}", kind, [mm], intr, encoding="16UC1",
                        codec=codec, depth_topic=COMPRESSED_DEPTH)  # fmt: skip
        assert grasp(["--bag", str(bag)]) == want, (kind, codec)
    rs = write_realsense_bag(tmp_path / "rs", [mm], intr, unit_m=0.001)
    assert grasp(["--bag", str(rs)]) == want

    floats = grasp(["--depth", str(root / "clutter" / "depth_0.npy"), "--intrinsics",
                    str(root / "primesense.intr")])  # fmt: skip
    bag = write_bag(tmp_path / "q", "ros1", [depth], intr, encoding="32FC1", codec="png",
                    depth_topic=COMPRESSED_DEPTH)  # fmt: skip
    quantized = grasp(["--bag", str(bag)])
    a, b = quantized["grasps"][0], floats["grasps"][0]
    assert np.linalg.norm(np.subtract(a["position_cam_m"], b["position_cam_m"])) < 0.003
    assert abs(a["angle_rad"] - b["angle_rad"]) < np.radians(5)
