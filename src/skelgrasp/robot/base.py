"""The two small interfaces a cell needs: an :class:`Arm` and a :class:`Gripper`.

Poses are 4x4 homogeneous transforms of the tool centre point (TCP) in the robot base
frame (``tcp_to_base``); lengths are metres, angles radians, forces newtons. A backend
implements these methods and raises :class:`~skelgrasp.robot.errors.RobotError`
subclasses when its device fails, never a bare socket or driver exception.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

__all__ = ["Arm", "Gripper", "GripperState", "MotionLimits"]


@dataclass(frozen=True)
class MotionLimits:
    """Speed and acceleration of a linear (TCP) move and of a joint move."""

    linear_speed_m_s: float = 0.25
    linear_accel_m_s2: float = 1.2
    joint_speed_rad_s: float = 1.05
    joint_accel_rad_s2: float = 1.4


@dataclass(frozen=True)
class GripperState:
    """What the gripper reports: finger opening, measured grip force, and whether it
    holds a part (``None`` where the device cannot tell)."""

    width_m: float
    force_n: float
    holding: bool | None = None


class Arm(abc.ABC):
    """A robot arm that moves its TCP in the base frame."""

    @abc.abstractmethod
    def move_linear(self, tcp_to_base: np.ndarray, *, speed_m_s: float, accel_m_s2: float) -> None:
        """Move the TCP in a straight line to ``tcp_to_base`` (4, 4); block until there."""

    @abc.abstractmethod
    def move_joints(
        self, joints_rad: np.ndarray, *, speed_rad_s: float, accel_rad_s2: float
    ) -> None:
        """Move to the joint positions ``joints_rad`` (one per joint); block until there."""

    @abc.abstractmethod
    def tcp_pose(self) -> np.ndarray:
        """The TCP's current pose in the base frame, (4, 4) float64."""

    def close(self) -> None:  # noqa: B027 - optional for backends without a connection
        """Release the connection; the default has none."""


class Gripper(abc.ABC):
    """A parallel-jaw gripper; widths are the distance between the fingers, in metres."""

    @abc.abstractmethod
    def home(self) -> None:
        """Reference the fingers (needed once after power-up); ends fully open."""

    @abc.abstractmethod
    def move(self, width_m: float) -> None:
        """Move the fingers to ``width_m`` apart, without force control."""

    @abc.abstractmethod
    def grip(self, width_m: float, force_n: float) -> bool:
        """Close on a part of nominal width ``width_m`` with ``force_n``; return whether a
        part is held afterwards."""

    @abc.abstractmethod
    def release(self) -> None:
        """Open after a grip, letting go of the part."""

    @abc.abstractmethod
    def state(self) -> GripperState:
        """The current opening, force and holding state."""

    def close(self) -> None:  # noqa: B027 - optional for backends without a connection
        """Release the connection; the default has none."""
