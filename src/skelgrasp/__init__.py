"""skelgrasp: training-free parallel-jaw grasp detection from one depth frame.

Implements and improves Vohra, Prakash & Behera, "Real-time Grasp Pose Estimation for
Novel Objects in Densely Cluttered Environment" (arXiv 2001.02076).

>>> from skelgrasp import detect, Intrinsics
>>> det = detect(depth_m, Intrinsics(525, 525, 319.5, 239.5, 640, 480))  # doctest: +SKIP
>>> det.best.position_cam_m  # doctest: +SKIP
"""

from ._version import __version__
from .config import (
    BoundaryConfig,
    CandidateConfig,
    CleanupConfig,
    DetectorConfig,
    EdgeConfig,
    GripperConfig,
    LoopConfig,
    PlanConfig,
    RankingConfig,
    RegionConfig,
    SelectionConfig,
    SkeletonConfig,
    SupportConfig,
)
from .core.camera import Intrinsics
from .core.errors import InputError
from .detector import detect, detect_cloud
from .grasps import grasps_of
from .io.intrinsics import load_intrinsics
from .result import Detection, Grasp, ObjectRegion
from .stream import Stream

__all__ = [
    "BoundaryConfig",
    "CandidateConfig",
    "CleanupConfig",
    "Detection",
    "DetectorConfig",
    "EdgeConfig",
    "Grasp",
    "GripperConfig",
    "InputError",
    "Intrinsics",
    "LoopConfig",
    "ObjectRegion",
    "PlanConfig",
    "RankingConfig",
    "RegionConfig",
    "SelectionConfig",
    "SkeletonConfig",
    "Stream",
    "SupportConfig",
    "__version__",
    "detect",
    "detect_cloud",
    "grasps_of",
    "load_intrinsics",
]
