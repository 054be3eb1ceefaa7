"""``skelgrasp demo`` and ``skelgrasp detect``: one frame (or a stream's frames) through
the detector, the JSON, the picture and a line per frame."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..core.errors import InputError
from ..io.output import grasp_line, write_outputs
from ..options import add_detector_options, config_from_args, positive_float

__all__ = ["add_demo_arguments", "add_detect_arguments", "run_demo", "run_detect"]

#: Metres per unit of 16-bit depth when nothing says otherwise (millimetres, REP 118).
DEFAULT_DEPTH_SCALE = 0.001


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder")
    p.add_argument("--seed", type=int, default=0)
    add_detector_options(p)


def add_detect_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--depth", type=Path, help="depth image: .png (16-bit), .npy, .tiff, .pcd")
    src.add_argument("--cloud", type=Path, help="unorganized cloud: .pcd, .ply, .npy (N x 3)")
    src.add_argument("--bag", type=Path, help="ROS 1 .bag or ROS 2 bag folder (sqlite3, mcap)")
    src.add_argument("--realsense", action="store_true", help="a live Intel RealSense camera")
    p.add_argument(
        "--color", type=Path,
        help="colour image registered to the depth: for the picture and the colour edges",
    )  # fmt: skip
    p.add_argument("--intrinsics", type=Path,
                     help="JSON, gqcnn .intr, ROS camera_info YAML, CameraInfo dump, Open3D "
                     "JSON, or a 3x3 K (JSON, text, .npy)")  # fmt: skip
    for name in ("fx", "fy", "cx", "cy"):
        p.add_argument(f"--{name}", type=float)
    p.add_argument("--width", type=int, help="image width for --cloud with --fx...")
    p.add_argument("--height", type=int, help="image height for --cloud with --fx...")
    p.add_argument("--depth-scale", type=positive_float,
                     help="metres per unit of 16-bit depth (0.001; a RealSense recording: its "
                     "own unit)")  # fmt: skip
    p.add_argument("--depth-kind", choices=("z", "range"), default="z")
    p.add_argument("--cam-to-base", type=Path, help="4x4 camera pose in the robot base")
    p.add_argument("--workspace-mask", type=Path,
                     help="PNG of the depth's size, non-zero = workspace")  # fmt: skip
    p.add_argument("--json", type=Path, help="write the result JSON here")
    p.add_argument("--viz", type=Path, help="write the stages picture (PNG) here")
    stream = p.add_argument_group("bag and camera")
    stream.add_argument("--depth-topic", help="bag: depth image topic (the first depth one)")
    stream.add_argument("--info-topic", help="bag: CameraInfo topic (the one beside the depth)")
    stream.add_argument("--color-topic", help="bag: colour image topic (none)")
    which = stream.add_mutually_exclusive_group()
    which.add_argument("--index", type=int, default=0, help="bag: detect on frame N (0)")
    which.add_argument("--all", action="store_true", help="every frame, as JSON Lines")
    stream.add_argument("--serial", help="realsense: the camera's serial number")
    add_detector_options(p)


def _intrinsics_from_args(args: argparse.Namespace, depth: Path | None):
    """The intrinsics of ``--intrinsics`` or ``--fx ...``; the image size, where they give
    none, from the depth image (or ``--width``/``--height`` for a cloud)."""
    from ..core.camera import Intrinsics
    from ..io.intrinsics import read_camera_file

    given = (args.height, args.width) if None not in (args.height, args.width) else None
    if args.intrinsics is not None:
        camera = read_camera_file(args.intrinsics)
        if camera.width is None and depth is not None:
            given = _shape_of(depth)
        if camera.width is None and given is None:
            raise InputError(f"{str(args.intrinsics)!r} gives no image size; add --width and "
                             "--height")  # fmt: skip
        intr = camera.intrinsics(given)
        _report_distortion(camera, intr)
        return intr
    values = [args.fx, args.fy, args.cx, args.cy]
    if any(v is None for v in values):
        raise InputError("give --intrinsics FILE or all of --fx --fy --cx --cy")
    shape = _shape_of(depth) if depth is not None else given
    if shape is None:
        raise InputError("--cloud with --fx ... needs --width and --height")
    return Intrinsics(*values, width=shape[1], height=shape[0])  # type: ignore[misc]


def _report_distortion(camera, intr) -> None:
    """A note on stderr for distortion coefficients, and a warning where they matter."""
    from ..io.intrinsics import DISTORTED_PX, distortion_shift_px

    if not any(camera.distortion):
        return
    coeffs = ", ".join(f"{c:.4g}" for c in camera.distortion)
    model = camera.distortion_model or "unnamed"
    print(f"note: the intrinsics file gives {model} distortion [{coeffs}]; skelgrasp takes "
          "the depth image as rectified", file=sys.stderr)  # fmt: skip
    shift = distortion_shift_px(camera, intr.shape)
    if shift > DISTORTED_PX:
        print(f"warning: this distortion moves pixels by up to {shift:.1f} px at the image's "
              "border: rectify the depth image (ROS image_proc, cv2.undistort) or expect "
              "grasps off by as much there", file=sys.stderr)  # fmt: skip


def _shape_of(path: Path) -> tuple[int, int]:
    from ..io.files import load_depth

    height, width = load_depth(path).shape
    return height, width


def _check_out(path: Path | None) -> None:
    if path is not None and not path.parent.is_dir():
        raise InputError(f"output folder {str(path.parent)!r} does not exist")


def _print_grasp(det) -> None:
    print(grasp_line(det))


def run_demo(args: argparse.Namespace) -> int:
    from ..detector import detect
    from ..synthetic import demo_scene

    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create output folder {str(args.out)!r}: {exc.strerror}") from None
    scene = demo_scene(args.seed)
    det = detect(
        scene.depth, scene.intrinsics, config=config_from_args(args),
        cam_to_base=scene.cam_to_world, color=scene.color[:, :, ::-1].copy(),
    )  # fmt: skip
    write_outputs(det, args.out / "grasp.json", args.out / "stages.png", scene.color)
    _print_grasp(det)
    print(f"wrote {args.out / 'grasp.json'} and {args.out / 'stages.png'}")
    return 0


def run_detect(args: argparse.Namespace) -> int:
    from ..detector import detect, detect_cloud
    from ..io.files import load_cloud, load_color, load_depth, load_mask, load_transform

    _check_out(args.json)
    _check_out(args.viz)
    config = config_from_args(args)
    cam_to_base = load_transform(args.cam_to_base) if args.cam_to_base else None
    if args.bag is not None or args.realsense:
        return _run_stream(args, config, cam_to_base)
    if args.depth is not None:
        intr = _intrinsics_from_args(args, args.depth)
        depth = load_depth(
            args.depth, intrinsics=intr, depth_scale=args.depth_scale or DEFAULT_DEPTH_SCALE,
            depth_kind=args.depth_kind,
        )
        mask = None if args.workspace_mask is None else load_mask(args.workspace_mask, depth.shape)
        color = load_color(args.color, depth.shape) if args.color else None
        rgb = None if color is None else color[:, :, ::-1].copy()  # BGR -> RGB
        det = detect(
            depth, intr, config=config, cam_to_base=cam_to_base, workspace_mask=mask, color=rgb
        )
    else:
        if args.workspace_mask is not None:
            raise InputError("--workspace-mask needs --depth (a cloud has no image grid)")
        intr = _intrinsics_from_args(args, None)
        det = detect_cloud(load_cloud(args.cloud), intr, config=config, cam_to_base=cam_to_base)
        color = load_color(args.color, det.depth.shape) if args.color else None
    write_outputs(det, args.json, args.viz, color)
    _print_grasp(det)
    return 0


def _run_stream(args: argparse.Namespace, config, cam_to_base) -> int:
    """``detect --bag`` / ``--realsense``: intrinsics come with the frames."""
    from ..io.frames import run_frames

    if args.intrinsics is not None or args.fx is not None or args.color is not None:
        raise InputError("--bag and --realsense bring their own intrinsics and colour")
    if args.index < 0:
        raise InputError(f"--index must be >= 0, got {args.index}")
    if args.bag is not None:
        from ..io.bag import read_bag

        frames = read_bag(
            args.bag, depth_topic=args.depth_topic, info_topic=args.info_topic,
            color_topic=args.color_topic, index=None if args.all else args.index,
            depth_scale=args.depth_scale, errors="report" if args.all else "raise",
        )  # fmt: skip
    else:
        from ..io.realsense import RealSenseCamera

        frames = RealSenseCamera.open(serial=args.serial).frames()
    return run_frames(
        frames, config=config, cam_to_base=cam_to_base, every_frame=args.all,
        workspace_mask=args.workspace_mask, json_path=args.json, viz_path=args.viz,
    )  # fmt: skip
