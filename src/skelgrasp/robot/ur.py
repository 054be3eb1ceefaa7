"""Universal Robots arms through ``ur_rtde`` (extra ``skelgrasp[ur]``).

``ur_rtde`` talks to the controller's RTDE interface (TCP port 30004): the receive
interface streams the robot state, the control interface uploads a small URScript and
sends it move commands. Both are created lazily, so reading the pose (``skelgrasp arm ur
--host H pose``) needs only the receive side, which is safe on a robot that is running
another program. Poses cross this edge as UR's ``[x, y, z, rx, ry, rz]``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import InputError
from .base import Arm
from .errors import ConnectionLost, DeviceError
from .poses import matrix_from_ur_pose, ur_pose_from_matrix

__all__ = ["URArm", "import_ur_rtde"]

# The receive interface is asked for these variables only (not the whole default recipe).
_RECEIVE_VARIABLES = ["timestamp", "actual_TCP_pose", "actual_q"]


def import_ur_rtde() -> tuple[Any, Any]:
    """The ``rtde_receive`` and ``rtde_control`` modules, or an install hint."""
    try:
        import rtde_control
        import rtde_receive
    except ImportError:
        raise InputError("the UR backend needs ur_rtde: pip install 'skelgrasp[ur]'") from None
    return rtde_receive, rtde_control


def _positive(value: float, name: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive number, got {value!r}")
    return float(value)


class URArm(Arm):
    """A UR arm at ``host``.

    ``receive`` and ``control`` may be given objects with the ``RTDEReceiveInterface`` /
    ``RTDEControlInterface`` methods used here (tests inject fakes); by default they are
    created from ``ur_rtde`` on first use.
    """

    def __init__(
        self,
        host: str,
        *,
        frequency_hz: float = -1.0,
        receive: Any = None,
        control: Any = None,
    ) -> None:
        self.host = host
        self.frequency_hz = frequency_hz
        self._receive = receive
        self._control = control

    @property
    def receive(self) -> Any:
        if self._receive is None:
            rtde_receive, _ = import_ur_rtde()
            try:
                self._receive = rtde_receive.RTDEReceiveInterface(
                    self.host, self.frequency_hz, _RECEIVE_VARIABLES
                )
            except RuntimeError as exc:
                raise ConnectionLost(
                    f"UR at {self.host}: cannot open RTDE receive: {exc}"
                ) from None
        return self._receive

    @property
    def control(self) -> Any:
        if self._control is None:
            _, rtde_control = import_ur_rtde()
            try:
                self._control = rtde_control.RTDEControlInterface(self.host, self.frequency_hz)
            except RuntimeError as exc:
                raise ConnectionLost(
                    f"UR at {self.host}: cannot open RTDE control: {exc}"
                ) from None
        return self._control

    def _check_connected(self, iface: Any, what: str) -> None:
        if not iface.isConnected():
            raise ConnectionLost(f"UR at {self.host}: RTDE {what} interface disconnected")

    def move_linear(self, tcp_to_base: np.ndarray, *, speed_m_s: float, accel_m_s2: float) -> None:
        pose = ur_pose_from_matrix(tcp_to_base)
        speed, accel = _positive(speed_m_s, "speed_m_s"), _positive(accel_m_s2, "accel_m_s2")
        ctrl = self.control
        self._check_connected(ctrl, "control")
        if not ctrl.moveL(pose, speed, accel):
            raise DeviceError(
                f"UR at {self.host} did not complete moveL to {[round(v, 4) for v in pose]} "
                "(protective stop, unreachable pose or program stopped)",
                command="moveL",
            )

    def move_joints(
        self, joints_rad: np.ndarray, *, speed_rad_s: float, accel_rad_s2: float
    ) -> None:
        q = np.asarray(joints_rad, dtype=np.float64)
        if q.shape != (6,) or not np.isfinite(q).all():
            raise InputError(f"a UR joint position is 6 finite angles in radians, got {q.tolist()}")
        speed, accel = _positive(speed_rad_s, "speed_rad_s"), _positive(accel_rad_s2, "accel")
        ctrl = self.control
        self._check_connected(ctrl, "control")
        if not ctrl.moveJ([float(v) for v in q], speed, accel):
            raise DeviceError(f"UR at {self.host} did not complete moveJ", command="moveJ")

    def tcp_pose(self) -> np.ndarray:
        recv = self.receive
        self._check_connected(recv, "receive")
        return matrix_from_ur_pose(recv.getActualTCPPose())

    def joints(self) -> np.ndarray:
        """The actual joint positions, (6,) radians."""
        recv = self.receive
        self._check_connected(recv, "receive")
        return np.asarray(recv.getActualQ(), dtype=np.float64)

    def close(self) -> None:
        if self._control is not None:
            self._control.stopScript()
            self._control.disconnect()
            self._control = None
        if self._receive is not None:
            self._receive.disconnect()
            self._receive = None
