"""The robot cell: arm and gripper interfaces, their backends, and the pick-and-place loop.

* :mod:`.base` - the :class:`Arm` and :class:`Gripper` interfaces;
* :mod:`.wsg50` - the Weiss WSG-50 over its TCP text interface (sockets, no extra);
* :mod:`.ur` - Universal Robots arms through ``ur_rtde`` (``skelgrasp[ur]``);
* :mod:`.sim` - the MuJoCo hand of :mod:`skelgrasp.sim` (``skelgrasp[sim]``);
* :mod:`.config`, :mod:`.loop` - ``skelgrasp run``: the paper's motion cycle (Sec. IV-B).

Drivers import their libraries lazily; importing this package is cheap.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "Arm",
    "CellConfig",
    "ConnectionLost",
    "DeviceError",
    "DeviceTimeout",
    "Gripper",
    "GripperState",
    "RobotError",
    "SimCell",
    "URArm",
    "WSG50",
    "load_cell_config",
    "run_loop",
]

_WHERE = {
    "Arm": "base",
    "Gripper": "base",
    "GripperState": "base",
    "CellConfig": "config",
    "load_cell_config": "config",
    "ConnectionLost": "errors",
    "DeviceError": "errors",
    "DeviceTimeout": "errors",
    "RobotError": "errors",
    "SimCell": "sim",
    "URArm": "ur",
    "WSG50": "wsg50",
    "run_loop": "loop",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
