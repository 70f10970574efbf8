"""Files written whole or not at all: a temporary file beside the target, then ``os.replace``, so a reader (or a
run stopped mid-write) never sees half a file."""

from __future__ import annotations

import json
import os


def write_text(path: str, text: str) -> None:
    """Replace the file at ``path`` with ``text`` atomically (the temporary ``.tmp-<name>`` is in the same folder)."""
    tmp = os.path.join(os.path.dirname(path), ".tmp-" + os.path.basename(path))
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def write_json(path: str, value, default=None) -> None:
    """``write_text`` of ``value`` as indented JSON (``default``: as ``json.dumps``, for types it cannot write)."""
    write_text(path, json.dumps(value, indent=1, default=default))
