"""One cache/resume scheme for every job that keeps finished work on disk.

An *entry* is one file holding a value and the key it was computed for (a dict of what the value
depends on, a configuration's ``repr``, a recording's seeds). A job asks for each piece of its work by
path and key before computing it: an entry written for that key is reused; a missing one, or one
written for another key, is computed and written atomically (:mod:`testbed.io`), so a killed job
leaves only complete entries and a rerun resumes from them.

A *corrupt* entry (unreadable, truncated, not the store's format) is recomputed too, and the atomic
write replaces it; a :class:`CacheWarning` names the file, so a damaged cache is never silent and
never stops a long job.

How an entry is stored is a *store*: :class:`JsonStore` (JSON values, the key inside the file or in
its name), :class:`ArrayStore` (named numpy arrays with the key as a string) and
:class:`RecordingStore` (a :class:`testbed.recording.Recording`, its key read from its metadata).
"""

from __future__ import annotations

import json
import os
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from testbed.io import atomic_save, atomic_write_text

#: What :func:`load` returns for an entry to compute (missing, another key's, or corrupt).
MISSING: Any = type("Missing", (), {"__repr__": lambda self: "MISSING"})()


class CacheWarning(UserWarning):
    """A cache entry could not be read and is computed again."""


class CorruptEntry(ValueError):
    """Raised by a store's ``read`` for a file that is not a whole entry of its format."""


class Store(Protocol):
    def read(self, path: Path) -> tuple[Any, Any]:
        """(key, value) of the entry at ``path``; :class:`CorruptEntry` if it is not one."""

    def write(self, path: Path, key: Any, value: Any) -> Any:
        """Write the entry atomically; returns ``value`` as a later :meth:`read` will give it."""


@dataclass(frozen=True)
class JsonStore:
    """JSON entries: ``{"key": ..., "value": ...}``, or (``keyed=False``, the key being in the file's
    name) the value alone. Keys and values are compared and returned as JSON reads them back.

    Attributes:
        keyed: Store the key in the file.
        indent: ``json.dumps`` indentation (None: one line).
        default: ``json.dumps`` hook for values JSON does not know (numpy scalars).
    """

    keyed: bool = True
    indent: int | None = 1
    default: Callable[[Any], Any] | None = None

    def normal(self, obj: Any) -> Any:
        return json.loads(json.dumps(obj, default=self.default))

    def read(self, path: Path) -> tuple[Any, Any]:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            return (data["key"], data["value"]) if self.keyed else (None, data)
        except (ValueError, KeyError, TypeError) as exc:  # JSON and UTF-8 errors are ValueErrors
            raise CorruptEntry(f"not a JSON cache entry ({type(exc).__name__}: {exc})") from None

    def write(self, path: Path, key: Any, value: Any) -> Any:
        data = {"key": key, "value": value} if self.keyed else value
        text = json.dumps(data, indent=self.indent, default=self.default)
        atomic_write_text(path, text)
        return json.loads(text)["value"] if self.keyed else json.loads(text)


@dataclass(frozen=True)
class ArrayStore:
    """An ``.npz`` of named arrays, with the key (a string, such as a configuration's ``repr``) saved
    under ``key_name``.

    Attributes:
        names: The arrays of an entry (all must be in the file).
        key_name: The array holding the key.
    """

    names: tuple[str, ...]
    key_name: str = "config"

    def read(self, path: Path) -> tuple[Any, Any]:
        try:
            with np.load(path, allow_pickle=False) as npz:
                return str(npz[self.key_name]), {name: npz[name] for name in self.names}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise CorruptEntry(f"not an .npz cache entry ({type(exc).__name__}: {exc})") from None

    def write(self, path: Path, key: Any, value: Any) -> Any:
        arrays = {name: value[name] for name in self.names}
        atomic_save(path, lambda fh: np.savez(fh, **{self.key_name: np.array(key)}, **arrays))
        return value


@dataclass(frozen=True)
class RecordingStore:
    """A :class:`testbed.recording.Recording`; its key is ``key_of(recording)`` (from its metadata).

    Attributes:
        key_of: The key a recording was made for (seeds, length, holds).
    """

    key_of: Callable[[Any], Any]

    def read(self, path: Path) -> tuple[Any, Any]:
        from testbed.recording import Recording, RecordingError

        try:
            rec = Recording.load(path)
        except RecordingError as exc:
            raise CorruptEntry(str(exc)) from None
        return self.key_of(rec), rec

    def write(self, path: Path, key: Any, value: Any) -> Any:
        value.save(path)
        return value


def load(path: str | os.PathLike | None, key: Any, store: Store) -> Any:
    """The value of the entry at ``path`` if it was written for ``key``, else :data:`MISSING`.

    A corrupt entry is :data:`MISSING` with a :class:`CacheWarning` naming the file.
    """
    if path is None or not Path(path).is_file():
        return MISSING
    try:
        stored, value = store.read(Path(path))
    except (CorruptEntry, OSError) as exc:
        warnings.warn(f"{path}: unreadable cache entry, computing it again ({exc})", CacheWarning, stacklevel=2)
        return MISSING
    if isinstance(store, JsonStore) and store.keyed:
        key = store.normal(key)
    return value if stored == key else MISSING


def save(path: str | os.PathLike, key: Any, value: Any, store: Store) -> Any:
    """Write the entry atomically; returns ``value`` as :func:`load` will give it."""
    return store.write(Path(path), key, value)


def cached(path: str | os.PathLike | None, key: Any, compute: Callable[[], Any], store: Store) -> Any:
    """The entry at ``path`` for ``key``, or ``compute()``'s value, written there (None: not cached)."""
    value = load(path, key, store)
    if value is MISSING:
        value = compute()
        if path is not None:
            value = save(path, key, value, store)
    return value
