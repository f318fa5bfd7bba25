"""Reading ``.npz`` files without running code from them.

``np.load(allow_pickle=True)`` runs any pickle inside a file. The VideoPose3D
convention stores dicts as pickled object arrays, so hdt reads every npz
through :func:`open_npz`: the file must start with a zip header, plain arrays
are read with ``allow_pickle=False``, and object arrays are unpickled by
:class:`RestrictedUnpickler`, which admits only what numpy arrays of dicts,
lists, strings and numbers need (:data:`ALLOWED_GLOBALS`) and refuses every
other global before it is looked up, let alone called.
"""

from __future__ import annotations

import collections
import pickle
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.lib import format as npy_format

ZIP_MAGIC = b"PK\x03\x04"


class NpzError(ValueError):
    """An npz file that hdt will not or cannot read; the message names the file and the reason."""


def _numpy_reconstructors() -> dict[str, Any]:
    """numpy's own pickle helpers, taken from what numpy arrays reduce to (no private imports)."""
    return {
        "_reconstruct": np.zeros(1).__reduce__()[0],
        "scalar": np.float64(0).__reduce__()[0],
        "_frombuffer": np.zeros(1).__reduce_ex__(5)[0],
    }


def _allowed_globals() -> dict[tuple[str, str], Any]:
    helpers = _numpy_reconstructors()
    out: dict[tuple[str, str], Any] = {}
    # numpy 1.x pickles name numpy.core, numpy 2.x numpy._core; both map to the running numpy's helpers.
    for core in ("numpy.core", "numpy._core"):
        out[(f"{core}.multiarray", "_reconstruct")] = helpers["_reconstruct"]
        out[(f"{core}.multiarray", "scalar")] = helpers["scalar"]
        out[(f"{core}.numeric", "_frombuffer")] = helpers["_frombuffer"]
    out[("numpy", "ndarray")] = np.ndarray
    out[("numpy", "dtype")] = np.dtype
    for builtins in ("builtins", "__builtin__"):  # __builtin__: protocol-2 pickles written by Python 2
        for t in (dict, list, tuple, set, frozenset, str, bytes, bytearray, int, float, bool, complex):
            out[(builtins, t.__name__)] = t
    out[("collections", "OrderedDict")] = collections.OrderedDict
    # protocol <= 2 pickles bytes (an array's raw data) as _codecs.encode(text, "latin1")
    out[("_codecs", "encode")] = _latin1_encode
    return out


def _latin1_encode(text: str, encoding: str = "latin1") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles use it for bytes: latin-1 text only, no other codec."""
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise pickle.UnpicklingError(f"refused _codecs.encode with encoding {encoding!r}")
    return text.encode("latin1")


ALLOWED_GLOBALS: dict[tuple[str, str], Any] = _allowed_globals()
"""``(module, name)`` -> object: everything an object array of dicts/lists/strings/numbers references."""


class RefusedGlobal(pickle.UnpicklingError):
    """A pickle referenced a global outside :data:`ALLOWED_GLOBALS`."""

    def __init__(self, module: str, name: str) -> None:
        super().__init__(f"{module}.{name}")
        self.qualified = f"{module}.{name}"


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays, dicts, lists, tuples, sets, strings, bytes and numbers; refuses the rest."""

    def find_class(self, module: str, name: str) -> Any:
        try:
            return ALLOWED_GLOBALS[(module, name)]
        except KeyError:
            raise RefusedGlobal(module, name) from None

    def persistent_load(self, pid: Any) -> Any:
        raise pickle.UnpicklingError("persistent ids are not allowed")


def _read_member(f: IO[bytes]) -> np.ndarray:
    """One ``.npy`` member: plain arrays by numpy without pickle, object arrays by the restricted unpickler."""
    version = npy_format.read_magic(f)
    if version == (1, 0):
        _, _, dtype = npy_format.read_array_header_1_0(f)
    elif version in ((2, 0), (3, 0)):
        _, _, dtype = npy_format.read_array_header_2_0(f)
    else:
        raise ValueError(f"unsupported .npy format version {version}")
    if dtype.hasobject:
        arr = RestrictedUnpickler(f).load()
        if not isinstance(arr, np.ndarray):
            raise ValueError(f"object member holds a {type(arr).__name__}, not an array")
        return arr
    f.seek(0)
    return npy_format.read_array(f, allow_pickle=False)


class SafeNpz:
    """An open npz file (see :func:`open_npz`): ``files``, ``z[key]``, ``key in z``; use as a context manager."""

    def __init__(self, path: Path, zf: zipfile.ZipFile) -> None:
        self.path = path
        self._zip = zf
        self._members = {n[:-4] if n.endswith(".npy") else n: n for n in zf.namelist()}
        self.files = list(self._members)

    def __contains__(self, key: object) -> bool:
        return key in self._members

    def __iter__(self) -> Iterator[str]:
        return iter(self.files)

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._members:
            raise KeyError(f"no array {key!r} (has {sorted(self.files)})")
        try:
            with self._zip.open(self._members[key]) as f:
                return _read_member(f)
        except RefusedGlobal as e:
            raise NpzError(
                f"{self.path}: refused to unpickle {e.qualified} in {key!r}: an npz may hold only numpy "
                "arrays, dicts, lists, strings and numbers (the file may be crafted to run code)"
            ) from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError,
                AttributeError, TypeError, IndexError, MemoryError) as e:
            raise NpzError(f"{self.path}: array {key!r} is not readable ({type(e).__name__}: {e})") from None

    def close(self) -> None:
        self._zip.close()

    def __enter__(self) -> SafeNpz:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_npz(path: str | Path) -> SafeNpz:
    """Open an npz for reading with :class:`RestrictedUnpickler`; errors are :class:`NpzError` naming the file.

    The zip header is checked first, so a bare pickle (or anything else) renamed ``.npz`` is refused
    before a byte of it is unpickled.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(4)
    except FileNotFoundError:
        raise NpzError(f"{path}: no such file") from None
    except OSError as e:
        raise NpzError(f"{path}: cannot read ({e.strerror or e})") from None
    if head != ZIP_MAGIC:
        raise NpzError(f"{path}: not a readable npz file (no zip header: a pickle or other file renamed .npz "
                       "is refused)")
    try:
        return SafeNpz(path, zipfile.ZipFile(path))
    except (OSError, zipfile.BadZipFile, ValueError) as e:
        raise NpzError(f"{path}: not a readable npz file ({e})") from None
