"""Files written whole or not at all: a temporary file beside the target, then ``os.replace``, so a reader (or a
run stopped mid-write) never sees half a file, and a failed write leaves the old file as it was."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable

import numpy as np

TMP_PREFIX = ".tmp-"  # temporary files start with this (in the target's folder)


def write_with(path: str, write: Callable, durable: bool = False) -> None:
    """Replace the file at ``path`` with what ``write(f)`` writes to a binary file, atomically; the file is
    readable by all (0644). ``durable``: fsync before the rename (checkpoints: survive a power cut)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=TMP_PREFIX, suffix=os.path.splitext(path)[1])
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are read by other users and tools
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_text(path: str, text: str) -> None:
    """Replace the file at ``path`` with ``text`` (UTF-8) atomically."""
    data = text.encode()
    write_with(path, lambda f: f.write(data))


def write_json(path: str, value, default=None) -> None:
    """``write_text`` of ``value`` as indented JSON (``default``: as ``json.dumps``, for types it cannot write)."""
    write_text(path, json.dumps(value, indent=1, default=default))


def write_json_and_table(path: str, result: dict, markdown: Callable[[dict], str]) -> str:
    """A benchmark's output: ``result`` as JSON at ``path`` and ``markdown(result)`` beside it (``.md``), each
    atomically; returns the markdown."""
    write_json(path, result)
    md = markdown(result)
    write_text(os.path.splitext(path)[0] + ".md", md)
    return md


def write_npz(path: str, arrays: dict, compressed: bool = False, durable: bool = False) -> None:
    """Replace the file at ``path`` with an ``.npz`` of ``arrays`` ({name: array}) atomically."""
    save = np.savez_compressed if compressed else np.savez
    write_with(path, lambda f: save(f, **arrays), durable)
