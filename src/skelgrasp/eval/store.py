"""Per-sample results on disk as they finish, so ``--resume`` continues a killed run.

Layout, inside the command's ``--out`` folder::

    samples/config.json   what was asked (a resumed run must ask the same)
    samples/KEY.png       a sample's gallery tile, when it has one (written first)
    samples/KEY.json      a finished sample: its CSV row and its tile's text lines

Every file is written to a temporary name and renamed, so a kill leaves either the whole
file or none; a sample counts as done when its JSON is there. The final CSV, JSON and
gallery are rebuilt from these files, so a resumed run writes the same outputs as an
uninterrupted one (the per-sample ``time_ms`` aside, which is measured once).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..core.errors import InputError
from ..io.atomic import write_atomic

__all__ = ["SampleStore", "StoredResult"]


class StoredResult:
    """A finished sample read back from disk: its row's fields as attributes.

    Stands in for :class:`~skelgrasp.eval.cornell.CornellResult` and
    :class:`~skelgrasp.eval.frames.FrameResult` in the summaries, which read only the
    row's fields (``correct``, ``failure``, ``found``, ... and ``to_dict()``).
    """

    def __init__(self, row: dict[str, Any]) -> None:
        self._row = row

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["_row"][name]
        except KeyError:
            raise AttributeError(name) from None

    def to_dict(self) -> dict[str, Any]:
        return dict(self._row)


def changed_settings(have: Any, wanted: Any, name: str = "") -> list[str]:
    """Dotted names of the settings that differ between two JSON documents: the
    differing leaves, and the keys that only one of them has."""
    if not (isinstance(have, dict) and isinstance(wanted, dict)):
        return [] if have == wanted else [name]
    out = []
    for key in sorted(set(have) | set(wanted)):
        inner = f"{name}.{key}" if name else str(key)
        if key in have and key in wanted:
            out += changed_settings(have[key], wanted[key], inner)
        else:
            out.append(inner)
    return out


def refuse_other_settings(out: Path, have: dict[str, Any], wanted: dict[str, Any]) -> None:
    """The ``--resume`` check: an :class:`InputError` naming the settings in which the run
    in ``out`` (``have``) differs from this one (``wanted``)."""
    if have != wanted:
        diff = ", ".join(changed_settings(have, wanted))
        raise InputError(f"--resume: {str(out)!r} was started with other settings ({diff})")


class SampleStore:
    """The ``samples/`` folder of one run; a fresh run empties it, ``resume`` reuses it."""

    def __init__(self, out: Path, wanted: dict[str, Any], *, resume: bool) -> None:
        self.folder = out / "samples"
        self._wanted = json.loads(json.dumps(wanted))
        self._ready = False  # the folder is set up at the first put: a run that fails
        config = self.folder / "config.json"  # before any sample leaves nothing behind
        if resume and config.is_file():
            refuse_other_settings(out, json.loads(config.read_text()), self._wanted)
            for stale in self.folder.glob(".*.tmp"):  # writes a kill interrupted
                stale.unlink()
            self._ready = True

    def _set_up(self) -> None:
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create {str(self.folder)!r}: {exc.strerror}") from None
        for old in self.folder.iterdir():  # a fresh run: nothing of an earlier one counts
            if old.is_file():
                old.unlink()
        config = json.dumps(self._wanted, indent=1, sort_keys=True).encode()
        write_atomic(self.folder / "config.json", config)
        self._ready = True

    def _path(self, name: str, suffix: str) -> Path:
        return self.folder / (re.sub(r"[^A-Za-z0-9._-]", "_", name) + suffix)

    def get(self, name: str) -> tuple[StoredResult, tuple[np.ndarray, list[str]] | None] | None:
        """The stored result and tile of sample ``name``, or None when it is not done."""
        path = self._path(name, ".json")
        if not self._ready or not path.is_file():
            return None
        record = json.loads(path.read_text())
        tile = None
        if record["tile_lines"] is not None:
            image = cv2.imread(str(self._path(name, ".png")), cv2.IMREAD_COLOR)
            if image is None:
                return None  # cannot happen after an atomic write; redo the sample
            tile = (image, record["tile_lines"])
        return StoredResult(record["row"]), tile

    def put(
        self, name: str, row: dict[str, Any], tile: tuple[np.ndarray, list[str]] | None
    ) -> None:
        """Store a finished sample: its tile first, then the JSON that marks it done."""
        if not self._ready:
            self._set_up()
        if tile is not None:
            ok, png = cv2.imencode(".png", tile[0])
            if not ok:
                raise InputError(f"cannot encode the tile of {name!r}")
            write_atomic(self._path(name, ".png"), png.tobytes())
        record = {"row": row, "tile_lines": None if tile is None else list(tile[1])}
        write_atomic(self._path(name, ".json"), json.dumps(record).encode())  # row order kept
