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

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from skelgrasp import Intrinsics, detect, load_intrinsics  # noqa: E402
from skelgrasp.bag import depth_from_image, read_bag  # noqa: E402
from skelgrasp.cli import main  # noqa: E402
from skelgrasp.errors import InputError  # noqa: E402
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


def write_bag(path, kind, frames, intr, *, encoding="32FC1", colors=None, extra_images=()):
    """Write ``frames`` (depth arrays) with a CameraInfo each; returns the bag's path.

    ``extra_images``: ``(topic, array, encoding)`` written before the depth topic.
    """
    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:
        path = path.with_suffix(".bag")
        writer = Writer1(path)
    else:
        storage = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=storage)
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    with writer:
        conns = {}
        for topic, msgtype in [
            *((t, "sensor_msgs/msg/Image") for t, _, _ in extra_images),
            (DEPTH, "sensor_msgs/msg/Image"),
            (INFO, "sensor_msgs/msg/CameraInfo"),
            *([(COLOR, "sensor_msgs/msg/Image")] if colors is not None else []),
        ]:
            conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        for topic, arr, enc in extra_images:
            msg = _image(ts, arr, enc, 1_000_000_000, ros1)
            writer.write(conns[topic], 1_000_000_000, serialize(msg, msg.__msgtype__))
        for i, depth in enumerate(frames):
            stamp = 1_000_000_000 + i * 100_000_000
            info = _camera_info(ts, intr, stamp, ros1)
            writer.write(conns[INFO], stamp, serialize(info, info.__msgtype__))
            msg = _image(ts, depth, encoding, stamp, ros1)
            writer.write(conns[DEPTH], stamp + 1000, serialize(msg, msg.__msgtype__))
            if colors is not None:
                msg = _image(ts, colors[i], "bgr8", stamp, ros1)
                writer.write(conns[COLOR], stamp + 2000, serialize(msg, msg.__msgtype__))
    return path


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
    from skelgrasp.io import load_depth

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
        ({"depth_topic": INFO}, "holds sensor_msgs/msg/CameraInfo, not sensor_msgs/msg/Image"),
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
    for doc, scene in zip(lines, scenes):
        want = detect(scene.depth, SMALL).to_dict(version="x")
        assert doc["grasps"] == want["grasps"] and doc["objects"] == want["objects"]
    assert not list(tmp_path.glob(".*.tmp"))
    assert "3 frames in" in capsys.readouterr().out


def test_cli_all_leaves_nothing_on_a_bad_frame(tmp_path, scenes, capsys):
    blank = np.zeros_like(scenes[0].depth)
    bag = write_bag(tmp_path / "b", "ros1", [scenes[0].depth, blank], SMALL)
    out = tmp_path / "all.jsonl"
    assert main(["detect", "--bag", str(bag), "--all", "--json", str(out)]) == 2
    assert "no valid pixel" in _error_line(capsys)
    assert not out.exists() and not list(tmp_path.glob(".*.tmp"))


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
    assert "no sensor_msgs/Image topic with a depth encoding" in _error_line(capsys)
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
