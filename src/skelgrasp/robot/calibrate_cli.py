"""``skelgrasp calibrate handeye`` and ``skelgrasp calibrate board`` from the shell.

Bad options, a bad config or folder and a refused calibration are one ``error: ...``
line and exit 2 with nothing written; a device that fails during the capture is exit 1,
as for ``skelgrasp run``. docs/robot.md ("Hand-eye calibration") describes both.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..options import positive_float

__all__ = ["add_arguments", "run"]

_SETUP = {"eye-in-hand": "eye_in_hand", "eye-to-hand": "eye_to_hand"}
_SETUP_OF_FRAME = {"cam_to_ee": "eye_in_hand", "cam_to_base": "eye_to_hand"}


def _squares(text: str) -> tuple[int, int]:
    parts = text.lower().replace("x", ",").split(",")
    try:
        x, y = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y squares, e.g. 7,5; got {text!r}") from None
    return x, y


def _count(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _board_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("board (a ChArUco board)")
    g.add_argument("--squares", type=_squares, default=(7, 5), metavar="X,Y",
                   help="chessboard squares along x and y (7,5)")  # fmt: skip
    g.add_argument("--square-m", type=positive_float, default=0.035,
                   help="side of a square on the print, metres (0.035)")  # fmt: skip
    g.add_argument("--marker-m", type=positive_float, default=0.026,
                   help="side of a marker, metres (0.026)")  # fmt: skip
    g.add_argument("--dictionary", default="DICT_5X5_100", help="ArUco dictionary (DICT_5X5_100)")
    g.add_argument("--legacy-pattern", action="store_true",
                   help="a board made by OpenCV < 4.6 with an even number of rows")  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="calibrate_kind", required=True, parser_class=type(parser))
    he = sub.add_parser("handeye", help="hand-eye calibration with a ChArUco board")
    src = he.add_argument_group("where the views come from")
    src.add_argument("--config", type=Path,
                     help="cell YAML: capture at calibration.poses (with --from: the setup "
                     "and output from its hand_eye key)")  # fmt: skip
    src.add_argument("--from", dest="folder", type=Path,
                     help="a calibration folder (images, poses.json) instead of a "
                     "capture")  # fmt: skip
    src.add_argument("--intrinsics", type=Path,
                     help="--from: the camera's intrinsics (else the file poses.json "
                     "names)")  # fmt: skip
    src.add_argument("--save", type=Path, help="capture: write the views into this folder")
    src.add_argument("--dry-run", action="store_true",
                     help="capture: check and list the poses, move nothing")  # fmt: skip
    he.add_argument("--setup", choices=tuple(_SETUP),
                    help="camera on the wrist or fixed (default: the config's hand_eye "
                    "key)")  # fmt: skip
    he.add_argument("--out", type=Path,
                    help="result JSON (default: the file the config's hand_eye names)")  # fmt: skip
    he.add_argument("--method", default="park",
                    choices=("park", "tsai", "horaud", "andreff", "daniilidis"),
                    help="OpenCV's calibrateHandEye solver (park)")  # fmt: skip
    lim = he.add_argument_group("refusal limits")
    lim.add_argument("--min-pairs", type=_count, default=8, help="usable views (8)")
    lim.add_argument("--min-rotation-deg", type=positive_float, default=5.0,
                     help="RMS rotation about a second axis between poses (5)")  # fmt: skip
    lim.add_argument("--max-residual-mm", type=positive_float, default=5.0,
                     help="RMS spread of the board's position (5)")  # fmt: skip
    lim.add_argument("--max-residual-deg", type=positive_float, default=1.0,
                     help="RMS spread of the board's rotation (1)")  # fmt: skip
    lim.add_argument("--max-spread-mm", type=positive_float, default=5.0,
                     help="leave-one-out spread of the transform's translation (5)")  # fmt: skip
    lim.add_argument("--max-spread-deg", type=positive_float, default=1.0,
                     help="leave-one-out spread of its rotation (1)")  # fmt: skip
    lim.add_argument("--min-corners", type=_count, default=6,
                     help="board corners a view needs (6)")  # fmt: skip
    _board_options(he)
    he.set_defaults(_run=run_handeye)

    board = sub.add_parser("board", help="write a printable ChArUco board (PNG)")
    board.add_argument("--out", type=Path, required=True, help="the PNG to write")
    board.add_argument("--dpi", type=positive_float, default=300.0, help="print resolution (300)")
    _board_options(board)
    board.set_defaults(_run=run_board)


def run(args: argparse.Namespace) -> int:
    """Entry point the top-level CLI calls."""
    return args._run(args)


def _board(args: argparse.Namespace):
    from .charuco import BoardSpec

    return BoardSpec(args.squares[0], args.squares[1], args.square_m, args.marker_m,
                     args.dictionary, args.legacy_pattern)  # fmt: skip


def run_board(args: argparse.Namespace) -> int:
    import cv2

    from ..core.errors import InputError
    from ..io.atomic import write_files
    from .charuco import board_image

    board = _board(args)
    image = board_image(board, dpi=args.dpi)
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise InputError(f"cannot encode the board for {str(args.out)!r}")
    write_files({args.out: png.tobytes()})
    square_px = round(board.square_m / 0.0254 * args.dpi)
    height, width = image.shape
    print(f"board: {board.squares_x}x{board.squares_y} squares of "
          f"{square_px / args.dpi * 25.4:.2f} mm ({square_px} px), markers "
          f"{board.marker_m * 1000:g} mm, {board.dictionary}; {width}x{height} px, "
          f"{width / args.dpi * 25.4:.0f} x {height / args.dpi * 25.4:.0f} mm at "
          f"{args.dpi:g} dpi")  # fmt: skip
    print(f"print at 100 %, measure a square and pass it as --square-m; wrote {args.out}")
    return 0


def run_handeye(args: argparse.Namespace) -> int:
    import numpy as np

    from ..core.errors import InputError
    from .calibrate import calibrate_views, load_folder, write_capture, write_result
    from .config import load_cell_config
    from .errors import RobotError
    from .handeye import HandEyeLimits

    board = _board(args)
    limits = HandEyeLimits(
        min_pairs=args.min_pairs, min_rotation_deg=args.min_rotation_deg,
        max_residual_mm=args.max_residual_mm, max_residual_deg=args.max_residual_deg,
        max_spread_mm=args.max_spread_mm, max_spread_deg=args.max_spread_deg,
    )  # fmt: skip
    if args.min_corners < 4:
        raise InputError(f"--min-corners must be at least 4, got {args.min_corners}")
    if args.config is None and args.folder is None:
        raise InputError("give --config CELL.yaml (capture) or --from DIR (a calibration folder)")
    cfg = load_cell_config(args.config, load_hand_eye=False) if args.config else None
    setup = _setup(args, cfg)
    out = _out(args, cfg)
    if args.folder is not None:
        if args.save is not None or args.dry_run:
            raise InputError("--save and --dry-run are for a capture, not with --from")
        views, camera = load_folder(args.folder, args.intrinsics)
    else:
        assert cfg is not None
        if args.intrinsics is not None:
            raise InputError("--intrinsics is for --from; a capture reads the camera's own")
        if args.save is not None and not args.save.is_dir():
            raise InputError(f"--save folder {str(args.save)!r} does not exist")
        try:
            captured = _capture(cfg, dry_run=args.dry_run)
        except RobotError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        if captured is None:
            return 0
        views, camera = captured
        if args.save is not None:
            write_capture(args.save, views, camera)
            print(f"saved {len(views)} views to {args.save}")
    result = calibrate_views(views, camera, board, setup=setup, method=args.method,
                             limits=limits, min_corners=args.min_corners)  # fmt: skip
    write_result(out, result, board)
    with np.printoptions(precision=5, suppress=True):
        print(f"{result.frame}:")
        print(result.matrix)
    print(f"wrote {out}")
    return 0


def _setup(args: argparse.Namespace, cfg) -> str:
    from ..core.errors import InputError

    from_config = _SETUP_OF_FRAME.get(cfg.hand_eye_frame) if cfg is not None else None
    given = _SETUP.get(args.setup) if args.setup else None
    if given and from_config and given != from_config:
        raise InputError(f"--setup {args.setup} disagrees with the config's hand_eye."
                         f"{cfg.hand_eye_frame}")  # fmt: skip
    setup = given or from_config
    if setup is None:
        raise InputError("give --setup eye-in-hand (camera on the wrist) or eye-to-hand "
                         "(camera fixed), or a config with hand_eye")  # fmt: skip
    return setup


def _out(args: argparse.Namespace, cfg) -> Path:
    from ..core.errors import InputError

    out = args.out if args.out is not None else (cfg.hand_eye_path if cfg is not None else None)
    if out is None:
        raise InputError("give --out FILE.json (or a config whose hand_eye names a file)")
    if out.suffix.lower() != ".json":
        raise InputError(f"the result is JSON: {str(out)!r} must end in .json (skelgrasp reads "
                         "a transform file by its suffix)")  # fmt: skip
    if not out.parent.is_dir():
        raise InputError(f"output folder {str(out.parent)!r} does not exist")
    return out


def _capture(cfg, *, dry_run: bool):
    """The views and camera of a capture at ``calibration.poses``; None for a dry run."""
    from ..core.errors import InputError
    from .calibrate import RealSenseColor, RosColor, capture_views
    from .poses import ur_pose_from_matrix

    if cfg.backend != "ur":
        raise InputError("the simulated cell's camera pose is given by the scene; there is "
                         "nothing to calibrate")  # fmt: skip
    cal = cfg.calibration
    if cal is None:
        raise InputError("the config has no calibration.poses to capture at (or give --from)")
    source = cfg.camera.source
    if source not in ("realsense", "ros"):
        raise InputError(f"camera.source {source} gives no live colour image; record the "
                         "images and poses and use --from DIR")  # fmt: skip
    if source == "ros" and cal.image_topic is None:
        raise InputError("camera.source ros: give calibration.image_topic, an image in the "
                         "depth's optical frame")  # fmt: skip
    if dry_run:
        print("dry run: the calibration poses are listed, nothing moves")
        for i, pose in enumerate(cal.poses):
            ur = ", ".join(f"{v:.4f}" for v in ur_pose_from_matrix(pose))
            print(f"  pose {i}: move_linear to ur_pose [{ur}] at {cal.speed_m_s:g} m/s")
        print(f"{len(cal.poses)} poses, all inside the workspace")
        return None
    from .ur import URArm

    camera: Any
    if source == "realsense":
        camera = RealSenseColor(serial=cfg.camera.serial)
    else:
        info = cal.info_topic or cfg.camera.info_topic
        camera = RosColor(cal.image_topic, info, timeout_s=cfg.camera.timeout_s)
    assert cfg.arm_host is not None
    arm = URArm(cfg.arm_host, limits=cfg.motion.limits)
    try:
        views = capture_views(arm, camera, cfg, log=print)
    finally:
        arm.close()
        camera.close()
    return views, camera.camera
