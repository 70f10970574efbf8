"""Checkpoints: a pytree of arrays plus JSON metadata in one ``.npz``, written atomically.

Leaves are stored under their pytree path (``.nae.lstm.layers[0].weight``); loading needs a template of the
same structure (built from the saved model config), and every name and shape is checked against it. A write
goes to a temporary file in the same folder and is renamed into place, so a reader never sees half a file.
"""

from __future__ import annotations

import json
import zipfile
import zlib

import jax
import numpy as np

from jaxnae import atomic

_META = "__meta__"


def _named_leaves(tree) -> dict:
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def save(path: str, tree, meta: dict, dtype=None, compressed: bool = True) -> None:
    """Write ``tree`` and ``meta`` to ``path`` atomically; floating leaves cast to ``dtype`` if given.

    ``compressed=False`` stores the arrays as they are: float32 weights shrink by only ~7% under zlib, which
    costs ~0.2 s a 3 MB training state (this CPU), the trainer's per-epoch ``last.npz`` of every seed."""
    _write(path, _named_leaves(tree), meta, dtype, compressed=compressed)


def _write(path: str, arrays: dict, meta: dict, dtype=None, min_ndim: int = 0, compressed: bool = True) -> None:
    if dtype is not None:
        arrays = {k: v.astype(dtype) if np.issubdtype(v.dtype, np.floating) and v.ndim >= min_ndim else v
                  for k, v in arrays.items()}
    arrays[_META] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    atomic.write_npz(path, arrays, compressed=compressed, durable=True)


def _read(path: str, names=None) -> tuple[dict, dict]:
    """(arrays, meta) of the checkpoint at ``path`` (only the arrays in ``names`` if given); a file that is
    missing, not an npz, or not a jaxnae checkpoint gets a ValueError naming it."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            raw_meta = archive[_META].tobytes() if _META in archive.files else None
            arrays = {k: archive[k] for k in archive.files if k != _META and (names is None or k in names)}
        meta = None if raw_meta is None else json.loads(raw_meta.decode())
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as exc:
        raise ValueError(f"{path}: cannot be read as a checkpoint ({type(exc).__name__}: {exc})") from exc
    if meta is None:
        raise ValueError(f"{path}: not a jaxnae checkpoint (no metadata)")
    return arrays, meta


def compact(src: str, dst: str, dtype=np.float16, meta_update: dict | None = None) -> None:
    """Rewrite checkpoint ``src`` as ``dst`` with its weight matrices (floating, 2-d or more) stored as ``dtype``;
    vectors (normalisation statistics in metres and m/s, biases, noise scales) stay as they are. Loads back as
    float32. ``meta_update``: keys added to (or replacing those of) the metadata, e.g. a ``data_source`` that a
    file written before it was recorded lacks.

    The shipped checkpoints are stored this way: the matrices are almost all of the bytes, and a float16
    normalisation mean would move positions by up to a millimetre, a tenth of the Leading Time's 1 cm ball.
    """
    stored, meta = _read(src)
    meta.update(meta_update or {})
    meta["stored_dtype"] = np.dtype(dtype).name + " (matrices)"
    _write(dst, stored, meta, dtype, min_ndim=2)


def read_meta(path: str) -> dict:
    return _read(path, names=())[1]


def load(path: str, template):
    """(tree shaped like ``template`` with float32 leaves, meta)."""
    stored, meta = _read(path)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    for key_path, leaf in leaves:
        name = jax.tree_util.keystr(key_path)
        if name not in stored:
            raise ValueError(f"{path}: checkpoint has no array '{name}'")
        value = stored.pop(name)
        if value.shape != np.shape(leaf):
            raise ValueError(f"{path}: array '{name}' has shape {value.shape}, expected {np.shape(leaf)}")
        out.append(value.astype(np.asarray(leaf).dtype))
    if stored:
        raise ValueError(f"{path}: unexpected arrays {sorted(stored)[:5]}")
    return jax.tree_util.tree_unflatten(treedef, out), meta
