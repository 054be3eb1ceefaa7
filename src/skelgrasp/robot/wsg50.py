"""Weiss Robotics WSG-50 through its text command interface (GCL) over TCP.

The gripper listens on TCP port 1000 by default. A command is one ASCII line, e.g.
``MOVE(42.0,50.0)``; the gripper acknowledges it at once with ``ACK MOVE`` and reports
``FIN MOVE`` when the motion has ended, or ``ERR MOVE <code>`` instead of either when it
refuses or fails. A query such as ``POS?`` is answered with one line ``POS=42.0``. Lines
starting with ``@`` are automatic status updates and are skipped here. Lengths on the
wire are millimetres and speeds mm/s; this API takes metres and newtons.

Every wait has a deadline: the acknowledgement must come within ``timeout_s``, the end
of a motion within ``motion_timeout_s``. A silent gripper raises
:class:`~skelgrasp.robot.errors.DeviceTimeout`, a closed or refused connection
:class:`~skelgrasp.robot.errors.ConnectionLost`, an error reply
:class:`~skelgrasp.robot.errors.DeviceError` with the code and its meaning. After any of
a timeout or a lost connection the socket is closed (a late reply must not be read as
the answer to the next command) and the next command connects again; an error reply
leaves the line in step. A grip that finds no part is not an error: :meth:`WSG50.grip`
returns False, whether the gripper ends it with ``FIN GRIP`` or ``ERR GRIP`` and the
grip state ``NO_PART``.
"""

from __future__ import annotations

import math
import socket
import time

from ..errors import InputError
from .base import Gripper, GripperState
from .errors import ConnectionLost, DeviceError, DeviceTimeout

__all__ = ["GRIP_STATES", "STATUS_CODES", "WSG50"]

# Status codes of the WSG command set (number -> name, meaning).
STATUS_CODES = {
    0: ("E_SUCCESS", "no error"),
    1: ("E_NOT_AVAILABLE", "device, service or data not available"),
    2: ("E_NO_SENSOR", "no sensor connected"),
    3: ("E_NOT_INITIALIZED", "device not initialized (home it first)"),
    4: ("E_ALREADY_RUNNING", "a motion is already running"),
    5: ("E_FEATURE_NOT_SUPPORTED", "feature not supported"),
    6: ("E_INCONSISTENT_DATA", "inconsistent data"),
    7: ("E_TIMEOUT", "timeout"),
    8: ("E_READ_ERROR", "read error"),
    9: ("E_WRITE_ERROR", "write error"),
    10: ("E_INSUFFICIENT_RESOURCES", "insufficient resources"),
    11: ("E_CHECKSUM_ERROR", "checksum error"),
    12: ("E_NO_PARAM_EXPECTED", "no parameter expected"),
    13: ("E_NOT_ENOUGH_PARAMS", "not enough parameters"),
    14: ("E_CMD_UNKNOWN", "unknown command"),
    15: ("E_CMD_FORMAT_ERROR", "command format error"),
    16: ("E_ACCESS_DENIED", "access denied"),
    17: ("E_ALREADY_OPEN", "interface already open"),
    18: ("E_CMD_FAILED", "command failed"),
    19: ("E_CMD_ABORTED", "command aborted"),
    20: ("E_INVALID_HANDLE", "invalid handle"),
    21: ("E_NOT_FOUND", "not found"),
    22: ("E_NOT_OPEN", "not open"),
    23: ("E_IO_ERROR", "I/O error"),
    24: ("E_INVALID_PARAMETER", "invalid parameter"),
    25: ("E_INDEX_OUT_OF_BOUNDS", "index out of bounds"),
    26: ("E_CMD_PENDING", "command pending"),
    27: ("E_OVERRUN", "data overrun"),
    28: ("E_RANGE_ERROR", "range error (width or speed outside the limits)"),
    29: ("E_AXIS_BLOCKED", "axis blocked"),
    30: ("E_FILE_EXISTS", "file already exists"),
}
_BY_NAME = {name: (name, text) for name, text in STATUS_CODES.values()}

# GRIPSTATE? values.
GRIP_STATES = ("IDLE", "GRASPING", "NO_PART", "PART_LOST", "HOLDING", "RELEASING",
               "POSITIONING", "ERROR")  # fmt: skip


def describe_code(code: str) -> str:
    """``E_RANGE_ERROR (range error ...)`` for a numeric or named status code."""
    token = code.split()[0] if code.split() else ""
    known = STATUS_CODES.get(int(token)) if token.isdigit() else _BY_NAME.get(token)
    if known is None:
        return code or "no code"
    rest = code[len(token) :].strip()
    return f"{known[0]} ({known[1]})" + (f": {rest}" if rest else "")


def _mm(value_m: float) -> str:
    return f"{value_m * 1000.0:.2f}"


class WSG50(Gripper):
    """A WSG-50 on ``host:port``.

    Parameters
    ----------
    host, port : str, int
        Address of the gripper's command interface (the GCL port, 1000 by default).
    timeout_s : float
        Deadline for connecting, for an acknowledgement and for a query's answer.
    motion_timeout_s : float
        Deadline for the end of a motion (``FIN``).
    speed_m_s : float
        Finger speed of every motion.
    max_width_m, max_force_n : float
        Limits checked before a command is sent (WSG-50: 0.110 m stroke, 80 N).
    release_pullback_m : float
        How far the fingers open on :meth:`release`.
    """

    def __init__(
        self,
        host: str,
        port: int = 1000,
        *,
        timeout_s: float = 3.0,
        motion_timeout_s: float = 10.0,
        speed_m_s: float = 0.05,
        max_width_m: float = 0.110,
        max_force_n: float = 80.0,
        release_pullback_m: float = 0.01,
    ) -> None:
        self.address = (host, int(port))
        self.timeout_s = timeout_s
        self.motion_timeout_s = motion_timeout_s
        self.speed_m_s = speed_m_s
        self.max_width_m = max_width_m
        self.max_force_n = max_force_n
        self.release_pullback_m = release_pullback_m
        self._sock: socket.socket | None = None
        self._buffer = b""

    @property
    def _where(self) -> str:
        return f"WSG-50 at {self.address[0]}:{self.address[1]}"

    # ---- connection -----------------------------------------------------------------
    def connect(self) -> None:
        """Open the TCP connection (done by the first command otherwise)."""
        if self._sock is not None:
            return
        try:
            sock = socket.create_connection(self.address, timeout=self.timeout_s)
        except TimeoutError:
            raise DeviceTimeout(f"{self._where}: no connection within {self.timeout_s} s") from None
        except OSError as exc:
            raise ConnectionLost(f"{self._where}: cannot connect: {exc.strerror or exc}") from None
        # Commands are short lines; without TCP_NODELAY each would wait for Nagle's timer.
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock, self._buffer = sock, b""

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock, self._buffer = None, b""

    def __enter__(self) -> WSG50:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _fail(self, error: Exception) -> Exception:
        self.close()
        return error

    def _send(self, line: str) -> None:
        self.connect()
        assert self._sock is not None
        try:
            self._sock.sendall((line + "\n").encode("ascii"))
        except OSError as exc:
            raise self._fail(
                ConnectionLost(f"{self._where}: connection lost sending {line}: {exc}")
            ) from None

    def _read_line(self, deadline: float, waiting_for: str) -> str:
        assert self._sock is not None
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise self._fail(
                    DeviceTimeout(f"{self._where} did not answer {waiting_for} in time")
                )
            self._sock.settimeout(left)
            try:
                chunk = self._sock.recv(4096)
            except TimeoutError:
                continue
            except OSError as exc:
                raise self._fail(
                    ConnectionLost(
                        f"{self._where}: connection lost waiting for {waiting_for}: {exc}"
                    )
                ) from None
            if not chunk:
                raise self._fail(
                    ConnectionLost(f"{self._where} closed the connection waiting for {waiting_for}")
                )
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return line.decode("ascii", errors="replace").strip()

    # ---- protocol -------------------------------------------------------------------
    def command(self, name: str, *args: str) -> None:
        """Send ``NAME(args)``, wait for ``ACK NAME`` and then ``FIN NAME``."""
        line = f"{name}({','.join(args)})"
        self._send(line)
        stage, deadline = "ACK", time.monotonic() + self.timeout_s
        while True:
            reply = self._read_line(deadline, f"{line} ({stage})")
            if not reply or reply.startswith("@"):
                continue
            word, _, rest = reply.partition(" ")
            cmd, _, code = rest.partition(" ")
            if cmd != name:
                continue  # a late reply to an earlier command
            if word == "ERR":
                raise DeviceError(
                    f"{self._where} refused {line}: {describe_code(code)}", command=name, code=code
                )
            if word == "ACK" and stage == "ACK":
                stage, deadline = "FIN", time.monotonic() + self.motion_timeout_s
            elif word == "FIN":
                return

    def query(self, name: str) -> str:
        """Send ``NAME?`` and return the value of the ``NAME=value`` answer."""
        self._send(f"{name}?")
        deadline = time.monotonic() + self.timeout_s
        while True:
            reply = self._read_line(deadline, f"{name}?")
            if reply.startswith(f"{name}="):
                return reply.split("=", 1)[1].strip()
            if reply.startswith(f"ERR {name}"):
                code = reply.split(" ", 2)[2] if reply.count(" ") >= 2 else ""
                raise DeviceError(
                    f"{self._where} refused {name}?: {describe_code(code)}", command=name, code=code
                )

    def _number(self, name: str) -> float:
        text = self.query(name)
        try:
            return float(text)
        except ValueError:
            raise self._fail(
                DeviceError(f"{self._where} answered {name}? with {text!r}, not a number")
            ) from None

    # ---- Gripper --------------------------------------------------------------------
    def _check_width(self, width_m: float) -> None:
        if not (math.isfinite(width_m) and 0.0 <= width_m <= self.max_width_m):
            raise InputError(f"width must be in [0, {self.max_width_m}] m, got {width_m!r}")

    def home(self) -> None:
        self.command("HOME")

    def move(self, width_m: float) -> None:
        self._check_width(width_m)
        self.command("MOVE", _mm(width_m), _mm(self.speed_m_s))

    def grip(self, width_m: float, force_n: float) -> bool:
        self._check_width(width_m)
        if not (math.isfinite(force_n) and 0.0 < force_n <= self.max_force_n):
            raise InputError(f"force must be in (0, {self.max_force_n}] N, got {force_n!r}")
        try:
            self.command("GRIP", f"{force_n:.2f}", _mm(width_m), _mm(self.speed_m_s))
        except DeviceError:
            # A grip that closed on nothing may end in ERR GRIP rather than FIN GRIP: the
            # grip state tells an empty grasp (a failed pick) from a fault.
            if self.grip_state() == "NO_PART":
                return False
            raise
        return self.grip_state() == "HOLDING"

    def release(self) -> None:
        self.command("RELEASE", _mm(self.release_pullback_m), _mm(self.speed_m_s))

    def grip_state(self) -> str:
        """The ``GRIPSTATE?`` answer as a name (``HOLDING``, ``NO_PART``, ...)."""
        value = int(self._number("GRIPSTATE"))
        return GRIP_STATES[value] if 0 <= value < len(GRIP_STATES) else f"UNKNOWN({value})"

    def state(self) -> GripperState:
        width_m = self._number("POS") / 1000.0
        force_n = self._number("FORCE")
        return GripperState(width_m, force_n, self.grip_state() == "HOLDING")
