"""``detect --realsense`` without hardware: frames injected through a pyrealsense2
``software_device`` (depth and colour sensors, a syncer), and the detect loop fed by it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from skelgrasp import Intrinsics, Stream, detect
from skelgrasp.cli import main
from skelgrasp.core.errors import InputError
from skelgrasp.io.frames import Frame, run_frames
from skelgrasp.synthetic import NoiseModel, SceneObject, render_scene

SMALL = Intrinsics(160.0, 160.0, 79.5, 59.5, 160, 120)
SCALE = 0.001
PERIOD_MS = 33.0


def _scene(seed: int, noise: bool):
    objects = [
        SceneObject("box", -0.05 + 0.01 * seed, 0.0, 0.3 * seed, (0.08, 0.04, 0.05)),
        SceneObject("cylinder", 0.07, 0.03, 0.0, (0.05, 0.05, 0.06)),
    ]
    return render_scene(objects, intrinsics=SMALL, camera_height_m=0.6,
                        noise=NoiseModel(enabled=noise), seed=seed)  # fmt: skip


@pytest.fixture(scope="module")
def clean():
    """Noiseless frames: aligning them to an identical colour camera is the identity."""
    return [_scene(seed, False) for seed in range(3)]


@pytest.fixture(scope="module")
def scenes():
    """Frames with depth noise and missing pixels, where librealsense's alignment (it
    splats every pixel's footprint) moves a few depth edges."""
    return [_scene(seed, True) for seed in range(3)]


class SoftwareCamera:
    """A pyrealsense2 software device whose depth and colour share one camera model
    (identity extrinsics), so aligning depth to colour leaves it unchanged."""

    def __init__(self, rs, depth_units, colors, intr: Intrinsics = SMALL, *, stop_after=None):
        self.rs, self.depth_units, self.colors = rs, depth_units, colors
        self.stop_after = stop_after
        self.injected = 0
        self.aligned: dict[int, np.ndarray] = {}  # stamp_ns -> aligned z16 depth
        dev = rs.software_device()
        self.depth_sensor, self.color_sensor = dev.add_sensor("Depth"), dev.add_sensor("Color")
        self.depth_profile = self.depth_sensor.add_video_stream(
            self._stream(rs.stream.depth, 0, 2, rs.format.z16, intr)
        )
        self.color_profile = self.color_sensor.add_video_stream(
            self._stream(rs.stream.color, 1, 3, rs.format.bgr8, intr))  # fmt: skip
        self.depth_sensor.add_read_only_option(rs.option.depth_units, SCALE)
        ext = rs.extrinsics()
        ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
        self.depth_profile.register_extrinsics_to(self.color_profile, ext)
        dev.create_matcher(rs.matchers.dlr_c)
        self.sync = rs.syncer(8)
        self.depth_sensor.open(self.depth_profile)
        self.color_sensor.open(self.color_profile)
        self.depth_sensor.start(self.sync)
        self.color_sensor.start(self.sync)
        self.device = dev

    def _stream(self, kind, uid, bpp, fmt, intr):
        rs = self.rs
        ri = rs.intrinsics()
        ri.width, ri.height, ri.ppx, ri.ppy = intr.width, intr.height, intr.cx, intr.cy
        ri.fx, ri.fy, ri.model, ri.coeffs = intr.fx, intr.fy, rs.distortion.none, [0] * 5
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height = kind, 0, uid, intr.width, intr.height
        vs.fps, vs.bpp, vs.fmt, vs.intrinsics = 30, bpp, fmt, ri
        return vs

    def _inject(self, sensor, profile, pixels, bpp, number):
        f = self.rs.software_video_frame()
        f.pixels, f.bpp, f.stride = pixels, bpp, bpp * pixels.shape[1]
        f.timestamp, f.frame_number = number * PERIOD_MS, number
        f.domain, f.profile = self.rs.timestamp_domain.hardware_clock, profile
        sensor.on_video_frame(f)

    def wait_for_frames(self, timeout_ms):
        """Inject the next depth/colour pair when nothing is queued, then wait."""
        ready = self.sync.poll_for_frames()
        if ready:
            return self._record(ready)
        if self.stop_after is not None and self.injected >= self.stop_after:
            raise KeyboardInterrupt  # the user's Ctrl-C
        if self.injected >= len(self.depth_units):
            raise RuntimeError("Frame didn't arrive within 5000")
        n = self.injected
        self._inject(
            self.depth_sensor,
            self.depth_profile.as_video_stream_profile(),
            self.depth_units[n],
            2,
            n,
        )
        self._inject(self.color_sensor, self.color_profile.as_video_stream_profile(),
                     self.colors[n], 3, n)  # fmt: skip
        self.injected += 1
        return self._record(self.sync.wait_for_frames(timeout_ms))

    def _record(self, frameset):
        """Keep librealsense's own alignment of each complete frameset, as the oracle."""
        aligned = self.rs.align(self.rs.stream.color).process(frameset)
        depth = aligned.get_depth_frame()
        if depth and aligned.get_color_frame():
            stamp = round(depth.get_timestamp() * 1e6)
            self.aligned[stamp] = np.asanyarray(depth.get_data()).copy()
        return frameset

    def depth_scale(self):
        return self.depth_sensor.as_depth_sensor().get_depth_scale()


@pytest.fixture
def rs():
    return pytest.importorskip(
        "pyrealsense2", reason="pyrealsense2 (skelgrasp[realsense]) or libusb-1.0 is missing",
        exc_type=ImportError,
    )  # fmt: skip


def _units(scenes):
    return [np.round(s.depth / SCALE).astype(np.uint16) for s in scenes]


def test_software_device_frames_are_the_injected_ones(rs, clean):
    from skelgrasp.io.realsense import RealSenseCamera

    units = _units(clean)
    colors = [s.color for s in clean]
    cam = SoftwareCamera(rs, units, colors)
    assert cam.depth_scale() == pytest.approx(SCALE)
    source = RealSenseCamera(cam.wait_for_frames, cam.depth_scale(), timeout_ms=1000)
    by_stamp = {round(n * PERIOD_MS * 1e6): n for n in range(len(units))}
    frames = []
    with pytest.raises(InputError, match="no frame from the RealSense camera in 1000 ms"):
        for frame in source.frames():
            frames.append(frame)
    assert len(frames) >= 2  # the syncer may hand the very first pair over separately
    assert [f.index for f in frames] == list(range(len(frames)))
    for frame in frames:
        n = by_stamp[frame.stamp_ns]
        assert frame.intrinsics == SMALL  # the aligned stream's, from the device
        np.testing.assert_array_equal(
            frame.depth_m, units[n].astype(np.float32) * np.float32(SCALE)
        )
        np.testing.assert_array_equal(frame.color, colors[n])


def test_software_device_detection_equals_detect_on_the_aligned_depth(rs, scenes):
    from skelgrasp.config import DetectorConfig
    from skelgrasp.io.frames import detect_frames
    from skelgrasp.io.realsense import RealSenseCamera

    units = _units(scenes)
    cam = SoftwareCamera(rs, units, [s.color for s in scenes], stop_after=3)
    source = RealSenseCamera(cam.wait_for_frames, cam.depth_scale())
    results = []
    with pytest.raises(KeyboardInterrupt):
        for frame, det in detect_frames(source.frames(), config=DetectorConfig()):
            results.append((frame, det))
    assert len(results) >= 2
    by_stamp = {round(n * PERIOD_MS * 1e6): n for n in range(len(units))}
    stream = Stream()  # detect_frames sends the frames through one
    for frame, det in results:
        aligned = cam.aligned[frame.stamp_ns]
        # alignment to an identical camera moves at most a few edge pixels
        assert np.mean(aligned != units[by_stamp[frame.stamp_ns]]) < 0.02
        want = stream.detect(aligned.astype(np.float32) * np.float32(SCALE), SMALL)
        got = det.to_dict(version="x")["grasps"]
        assert got and got == want.to_dict(version="x")["grasps"]


def test_live_loop_runs_until_ctrl_c(rs, scenes, tmp_path):
    from skelgrasp.config import DetectorConfig
    from skelgrasp.io.realsense import RealSenseCamera

    units = _units(scenes)
    cam = SoftwareCamera(rs, units, [s.color for s in scenes], stop_after=3)
    stopped = []
    source = RealSenseCamera(cam.wait_for_frames, cam.depth_scale(),
                             stop=lambda: stopped.append(True))  # fmt: skip
    out, lines = tmp_path / "live.jsonl", []
    rc = run_frames(source.frames(), config=DetectorConfig(), every_frame=True, json_path=out,
                    echo=lines.append)  # fmt: skip
    assert rc == 0 and stopped == [True]
    docs = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(docs) >= 2 and [d["index"] for d in docs] == list(range(len(docs)))
    assert lines[-3] == "stopped (Ctrl-C)"
    assert lines[-2].startswith(f"{len(docs)} frames in ") and lines[-2].endswith(" Hz")
    assert all(d["grasps"] for d in docs)


def test_no_camera_is_one_error_line(rs, capsys):
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    assert main(["detect", "--realsense"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: no RealSense camera is connected"]


def test_loop_with_an_injected_source(scenes, tmp_path):
    """The loop itself, fed by a plain list: one frame, and every frame."""
    from skelgrasp.config import DetectorConfig

    frames = [Frame(s.depth, SMALL, s.color, index=i, stamp_ns=i * 10) for i, s in
              enumerate(scenes)]  # fmt: skip
    one, lines = tmp_path / "one.json", []
    assert run_frames(frames, config=DetectorConfig(), json_path=one, echo=lines.append) == 0
    want = detect(scenes[0].depth, SMALL).to_dict(version="x")
    assert json.loads(one.read_text())["grasps"] == want["grasps"]
    assert lines == [lines[0]] and lines[0].startswith("frame 0 @ 0.000 s: grasp on object")
    every = tmp_path / "all.jsonl"
    run_frames(frames, config=DetectorConfig(), every_frame=True, json_path=every,
               echo=lines.append)  # fmt: skip
    docs = [json.loads(line) for line in every.read_text().splitlines()]
    assert [(d["index"], d["stamp_ns"]) for d in docs] == [(0, 0), (1, 10), (2, 20)]
    with pytest.raises(InputError, match="the source gave no frame"):
        run_frames([], config=DetectorConfig(), every_frame=True, json_path=tmp_path / "e.jsonl")
    assert not (tmp_path / "e.jsonl").exists() and not list(tmp_path.glob(".*.tmp"))
