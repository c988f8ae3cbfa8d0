"""A restricted unpickler: plain data and numpy arrays, nothing that can run code.

``pickle.load`` calls whatever function a file names, so a pickle from elsewhere (a dataset, a
model file a user points to) can run any command. :func:`safe_load` resolves every global the
pickle asks for from a fixed table instead of importing it: by default the built-in containers,
numbers, strings and bytes, and numpy's array and dtype reconstructors. Anything else is refused
with an :class:`~pipeline.core.errors.InputError` before it is called. Callers that need more (the
MANO
loader's chumpy and scipy stand-ins) pass their own entries in ``allow``, each mapped to the
harmless object to use in its place.

Arrays of dtype ``object`` are rebuilt only from elements that pass the same table, so an object
array can hold numbers or strings but never an instance of an arbitrary class.
"""

from __future__ import annotations

import collections
import io
import os
import pickle
from collections.abc import Mapping
from typing import IO, Any

import numpy as np

from pipeline.core.errors import InputError

__all__ = ["DEFAULT_ALLOWED", "safe_load", "safe_loads"]


def _latin1_encode(text: str, encoding: str = "latin1") -> bytes:
    """Stand-in for ``_codecs.encode``: Python 3 writes ``bytes`` that way at protocols 0-2."""
    if encoding.lower().replace("_", "-") not in ("latin1", "latin-1", "iso-8859-1"):
        raise pickle.UnpicklingError(f"codec {encoding!r} is not allowed")
    if not isinstance(text, str):
        raise pickle.UnpicklingError("_codecs.encode of a non-string")
    return text.encode("latin1")


def _numpy_globals() -> dict[tuple[str, str], Any]:
    """numpy's own pickle helpers, taken from what numpy itself emits (no private imports)."""
    reconstruct = np.empty(0).__reduce__()[0]
    scalar = np.float64(0.0).__reduce__()[0]
    frombuffer = np.empty(1).__reduce_ex__(5)[0]
    table: dict[tuple[str, str], Any] = {
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
    }
    # numpy 2 moved numpy.core to numpy._core; files written by numpy 1 (and Python 2) use the
    # old name, so both are admitted and both map to the same functions.
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        table[(module, "_reconstruct")] = reconstruct
        table[(module, "scalar")] = scalar
    for module in ("numpy.core.numeric", "numpy._core.numeric"):
        table[(module, "_frombuffer")] = frombuffer
    return table


def _builtin_globals() -> dict[tuple[str, str], Any]:
    types: dict[str, Any] = {
        "dict": dict,
        "list": list,
        "tuple": tuple,
        "set": set,
        "frozenset": frozenset,
        "int": int,
        "float": float,
        "complex": complex,
        "bool": bool,
        "str": str,
        "bytes": bytes,
        "bytearray": bytearray,
    }
    table: dict[tuple[str, str], Any] = {}
    # Python 2 pickles name the module __builtin__.
    for module in ("builtins", "__builtin__"):
        for name, obj in types.items():
            table[(module, name)] = obj
    table[("collections", "OrderedDict")] = collections.OrderedDict
    table[("_codecs", "encode")] = _latin1_encode
    return table


#: The globals every :func:`safe_load` admits, as ``(module, name) -> object to use``.
DEFAULT_ALLOWED: Mapping[tuple[str, str], Any] = {**_builtin_globals(), **_numpy_globals()}


#: A pickle may ask for at most this many bytes beyond twice its own size in one allocation: its
#: arrays' data is in the file, so a small file that asks for gigabytes is lying.
ALLOCATION_SLACK_BYTES = 64 << 20


class _RestrictedUnpickler(pickle.Unpickler):
    """Resolves globals from a table; never imports. The callables that allocate by a number
    they are given (``bytes(n)``, ``bytearray(n)``, numpy's array constructors) are wrapped to
    refuse sizes the file cannot hold."""

    def __init__(
        self,
        file: IO[bytes],
        allowed: Mapping[tuple[str, str], Any],
        encoding: str,
        max_bytes: int,
    ):
        super().__init__(file, encoding=encoding)
        self._allowed = allowed
        self._max_bytes = max_bytes

    def find_class(self, module: str, name: str) -> Any:
        try:
            found = self._allowed[(module, name)]
        except KeyError:
            raise _Refused(f"{module}.{name}") from None
        return self._guarded(found)

    def _guarded(self, found: Any) -> Any:
        limit = self._max_bytes
        if found in (bytes, bytearray):

            def sized(*args, _type=found):
                if args and isinstance(args[0], int) and args[0] > limit:
                    raise _TooLarge(f"{_type.__name__}({args[0]:,})", limit)
                return _type(*args)

            return sized
        if found is _RECONSTRUCT:

            def reconstruct(cls, shape, dtype_code):
                _check_size(shape, 1, limit)
                return _RECONSTRUCT(
                    np.ndarray if cls is _GUARDED_NDARRAY else cls, shape, dtype_code
                )

            return reconstruct
        if found is np.ndarray:
            return _GUARDED_NDARRAY
        return found


class _TooLarge(pickle.UnpicklingError):
    def __init__(self, what: str, limit: int) -> None:
        super().__init__(
            f"asks for {what} bytes, more than a pickle of this size can hold ({limit:,})"
        )


_RECONSTRUCT = np.empty(0).__reduce__()[0]


def _check_size(shape: Any, itemsize: int, limit: int) -> None:
    dims = shape if isinstance(shape, tuple | list) else (shape,)
    if all(isinstance(d, int) for d in dims):
        total = itemsize
        for d in dims:
            total *= max(d, 0)
        if total > limit:
            raise _TooLarge(f"an array of shape {tuple(dims)}, {total:,}", limit)


def _GUARDED_NDARRAY(*args, **kwargs):
    raise pickle.UnpicklingError("numpy.ndarray called directly (not as numpy pickles arrays)")


class _Refused(pickle.UnpicklingError):
    """A global outside the table; carries its dotted name."""


def _unpickle(
    file: IO[bytes],
    where: str | None,
    allowed: Mapping[tuple[str, str], Any],
    encoding: str,
    size: int | None = None,
) -> Any:
    if size is None:
        try:
            size = os.fstat(file.fileno()).st_size
        except (AttributeError, OSError, io.UnsupportedOperation):
            size = 1 << 30  # a stream of unknown length: a gigabyte at most
    max_bytes = 2 * size + ALLOCATION_SLACK_BYTES
    try:
        return _RestrictedUnpickler(file, allowed, encoding, max_bytes).load()
    except _Refused as refused:
        raise InputError(where, f"refusing to load this pickle: it asks for {refused}") from None
    except _TooLarge as large:
        raise InputError(where, f"refusing to load this pickle: it {large}") from None
    except InputError:
        raise
    except EOFError:
        raise InputError(where, "not a complete pickle (the file ends too early)") from None
    except RecursionError:
        raise InputError(where, "not a readable pickle (nested too deeply)") from None
    except Exception as error:
        # Whatever a malformed pickle makes the parser raise is bad input, said in one line.
        detail = " ".join(str(error).split()) or type(error).__name__
        raise InputError(
            where, f"not a readable pickle ({type(error).__name__}: {detail})"
        ) from None


def _table(allow: Mapping[tuple[str, str], Any] | None) -> Mapping[tuple[str, str], Any]:
    return DEFAULT_ALLOWED if not allow else {**DEFAULT_ALLOWED, **allow}


def safe_load(
    path_or_file: str | os.PathLike[str] | IO[bytes],
    *,
    allow: Mapping[tuple[str, str], Any] | None = None,
    encoding: str = "latin1",
) -> Any:
    """Unpickle a file, admitting only plain data, numpy arrays and what ``allow`` adds.

    Parameters
    ----------
    path_or_file
        A path, or a binary file object open for reading.
    allow
        Extra globals to admit, ``{(module, name): replacement}``: the unpickler uses
        ``replacement`` wherever the pickle names ``module.name``. Give stand-ins, not the real
        classes, unless the real one is harmless to call with any arguments.
    encoding
        How to decode Python 2 ``str`` objects. ``"latin1"`` (the default) is what numpy arrays
        written by Python 2 need, and changes nothing for Python 3 pickles.

    Returns
    -------
    Any
        The unpickled object.

    Raises
    ------
    InputError
        The file is missing or unreadable, is not a complete pickle, or asks for a global that
        is not admitted (``"refusing to load this pickle: it asks for os.system"``).
    """
    table = _table(allow)
    if isinstance(path_or_file, str | os.PathLike):
        path = os.fspath(path_or_file)
        try:
            with open(path, "rb") as file:
                return _unpickle(file, path, table, encoding)
        except FileNotFoundError:
            raise InputError(path, "no such file") from None
        except IsADirectoryError:
            raise InputError(path, "is a folder, not a pickle file") from None
        except PermissionError:
            raise InputError(path, "cannot be read (permission denied)") from None
    where = getattr(path_or_file, "name", None)
    return _unpickle(path_or_file, where if isinstance(where, str) else None, table, encoding)


def safe_loads(
    data: bytes,
    *,
    allow: Mapping[tuple[str, str], Any] | None = None,
    encoding: str = "latin1",
    where: str | None = None,
) -> Any:
    """:func:`safe_load` for bytes in memory; ``where`` names them in error messages."""
    return _unpickle(io.BytesIO(data), where, _table(allow), encoding, size=len(data))
