"""Results worth keeping between commands, on disk: a calibration's Kc, a camera motion's plan, a table's texture,
a run's convergence prediction.

Each is a file ``$RTP_CACHE_DIR/KIND/KEY.EXT`` (default ``~/.cache/rt_pipeline``), written once to a temporary
file and renamed into place, so that a reader finds a whole file or none. A key is the sha256 of what the result
depends on (``key``) and of every source file of the pipeline and the emulators (``code_digest``): a change of
the code makes a new key, and an old file is never read again. A cache that cannot be read or written costs the
work next time, nothing else.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

CACHE_ENV = "RTP_CACHE_DIR"
_CODE_ROOTS = (Path(__file__).resolve().parents[1], Path(__file__).resolve().parents[2] / "hw_emulators")


def root() -> Path:
    """``$RTP_CACHE_DIR``, else ``~/.cache/rt_pipeline``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "rt_pipeline")


@functools.cache
def code_digest() -> bytes:
    """sha256 of every ``.py`` file of ``rt_pipeline`` and ``hw_emulators`` (paths and contents)."""
    h = hashlib.sha256()
    for base in _CODE_ROOTS:
        for path in sorted(base.rglob("*.py")):
            h.update(path.relative_to(base).as_posix().encode())
            h.update(path.read_bytes())
    return h.digest()


def key(*parts: Any) -> str:
    """A key for a result that depends on ``parts`` (JSON, or their repr) and on the code."""
    h = hashlib.sha256(json.dumps(parts, sort_keys=True, default=repr).encode())
    h.update(code_digest())
    return h.hexdigest()[:32]


def read_json(kind: str, name: str) -> Any | None:
    try:
        return json.loads((root() / kind / f"{name}.json").read_text())
    except (OSError, ValueError):
        return None


def write_json(kind: str, name: str, value: Any) -> None:
    _write(kind, f"{name}.json", json.dumps(value).encode())


def read_pickle(kind: str, name: str) -> Any | None:
    """An object this project pickled under ``name`` (files of the user's own cache folder only)."""
    try:
        with open(root() / kind / f"{name}.pickle", "rb") as fh:
            return pickle.load(fh)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError, ValueError):
        return None


def write_pickle(kind: str, name: str, value: Any) -> None:
    _write(kind, f"{name}.pickle", pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))


def kept(kind: str, name: str, make: Callable[[], T], of_type: type) -> T:
    """The object kept under ``name`` if it is an ``of_type``, else ``make()``, kept there for next time."""
    value = read_pickle(kind, name)
    if not isinstance(value, of_type):
        value = make()
        write_pickle(kind, name, value)
    return value


def _write(kind: str, filename: str, data: bytes) -> None:
    folder = root() / kind
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.replace(tmp, folder / filename)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        pass  # an unwritable cache costs the work next time, nothing else
