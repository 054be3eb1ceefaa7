"""Files written atomically, so that a failed or killed run never leaves half a file.

* :func:`write_atomic`: one file, through a temporary file beside it, renamed;
* :func:`write_files`: several files all-or-nothing;
* :func:`save_json`: indented JSON through :func:`write_atomic`;
* :class:`JsonLinesWriter`: JSON Lines written as they go, published when complete.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from ..core.errors import InputError

__all__ = ["JsonLinesWriter", "save_json", "write_atomic", "write_files"]


def _temporary(path: Path) -> Path:
    """The temporary beside ``path`` (hidden, so a glob of results never takes it)."""
    return path.with_name(f".{path.name}.tmp")


def write_atomic(path: str | Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` atomically: a temporary file beside it, then a rename.

    Raises
    ------
    InputError
        The folder does not exist, or the file cannot be written (the temporary is
        removed).
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError(f"output folder {str(path.parent)!r} does not exist")
    tmp = _temporary(path)
    try:
        if isinstance(data, str):
            tmp.write_text(data)
        else:
            tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write {str(path)!r}: {exc.strerror}") from None


def write_files(files: dict[Path, bytes]) -> None:
    """Write several files all-or-nothing: temporary files first, then rename them all.

    On any error the temporaries are removed and none of the targets is touched.
    """
    temps: dict[Path, Path] = {}
    try:
        for path, data in files.items():
            if not path.parent.is_dir():
                raise InputError(f"output folder {str(path.parent)!r} does not exist")
            tmp = _temporary(path)
            temps[path] = tmp
            tmp.write_bytes(data)
        for path in temps:
            if path.is_dir():
                raise InputError(f"output {str(path)!r} is a folder")
        for path, tmp in temps.items():
            tmp.replace(path)
    except OSError as exc:
        raise InputError(f"cannot write {exc.filename or 'output'}: {exc.strerror}") from None
    finally:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)


def save_json(path: str | Path, data: object) -> None:
    """Write ``data`` as indented JSON, atomically (:func:`write_atomic`)."""
    write_atomic(path, json.dumps(data, indent=2) + "\n")


class JsonLinesWriter:
    """A JSON Lines file written as it goes and published only when complete.

    Lines go to a temporary file beside ``path`` (flushed after each line); closing
    without an error renames it to ``path``; an error removes it, so a failed run leaves
    neither a partial ``path`` nor the temporary file.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise InputError(f"output folder {str(self.path.parent)!r} does not exist")
        if self.path.is_dir():
            raise InputError(f"output {str(self.path)!r} is a folder")
        self._tmp = _temporary(self.path)
        self._file: IO[str] | None = None
        self.lines = 0

    def __enter__(self) -> JsonLinesWriter:
        try:
            self._file = self._tmp.open("w", encoding="utf-8")
        except OSError as exc:
            raise InputError(f"cannot write {str(self._tmp)!r}: {exc.strerror}") from None
        return self

    def write(self, record: dict[str, Any]) -> None:
        assert self._file is not None, "use JsonLinesWriter as a context manager"
        try:
            self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
            self._file.flush()
        except OSError as exc:
            raise InputError(f"cannot write {str(self._tmp)!r}: {exc.strerror}") from None
        self.lines += 1

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        assert self._file is not None
        self._file.close()
        if exc_type is None:
            try:
                os.replace(self._tmp, self.path)
                return
            except OSError as err:
                self._tmp.unlink(missing_ok=True)
                raise InputError(f"cannot write {str(self.path)!r}: {err.strerror}") from None
        self._tmp.unlink(missing_ok=True)
