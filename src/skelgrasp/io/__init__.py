"""Frames in and results out: files (:mod:`.files`), intrinsics files (:mod:`.intrinsics`),
ROS messages (:mod:`.messages`), frame sources and their loop (:mod:`.frames`,
:mod:`.bag`, :mod:`.realsense`), the JSON and atomic writes (:mod:`.output`) and the
stages picture (:mod:`.viz`). The file loaders are also importable from here, as
``skelgrasp.io.load_depth`` and so on."""

from .atomic import save_json, write_files
from .files import (
    decode_image,
    fit_color,
    load_cloud,
    load_color,
    load_depth,
    load_mask,
    load_transform,
)
from .intrinsics import load_intrinsics

__all__ = [
    "decode_image",
    "fit_color",
    "load_cloud",
    "load_color",
    "load_depth",
    "load_intrinsics",
    "load_mask",
    "load_transform",
    "save_json",
    "write_files",
]
