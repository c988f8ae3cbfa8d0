"""Reading ``.npz`` files that may be damaged or hostile: one checked reader for every stage.

``numpy.load`` on a damaged archive raises any of half a dozen exception types
(``zipfile.BadZipFile`` is not an ``OSError``), loads object arrays only through pickle, and
allocates whatever a member's header declares before it finds the data short. :func:`read_npz`
looks at each member's header first (its dtype and shape, without reading the data), refuses
objects and members whose declared size the archive cannot hold, and turns every failure into
one :class:`~pipeline.core.errors.InputError` naming the file.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipeline.core.errors import InputError

__all__ = ["MAX_MEMBER_BYTES", "read_npz"]

#: The largest array one member may declare (bytes): a ten-minute session's largest result
#: (C, F, 2, 21) at 16 cameras is under 200 MB.
MAX_MEMBER_BYTES = 8 << 30


def read_npz(
    path: str | os.PathLike[str],
    keys: Iterable[str] | None = None,
    *,
    missing_hint: str = "",
    max_member_bytes: int = MAX_MEMBER_BYTES,
) -> dict[str, NDArray]:
    """The arrays of an ``.npz`` file (all of them, or ``keys``), each checked before it loads.

    Parameters
    ----------
    path
        The file.
    keys
        The members wanted (each must be there); ``None``: every member.
    missing_hint
        Said after "no such file" (e.g. "run the triangulate stage first").
    max_member_bytes
        A member that declares more is refused before anything is allocated.

    Raises
    ------
    InputError
        The file is missing, a folder, not a zip archive, truncated or corrupt; a wanted member is
        missing; a member holds Python objects, declares more than ``max_member_bytes``, or more
        data than the archive holds.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file" + (f" ({missing_hint})" if missing_hint else ""))
    if path.is_dir():
        raise InputError(path, "is a folder, not an .npz file")
    try:
        with zipfile.ZipFile(path) as archive:
            members = {info.filename.removesuffix(".npy"): info for info in archive.infolist()}
            wanted = list(members) if keys is None else list(keys)
            absent = [key for key in wanted if key not in members]
            if absent:
                raise InputError(path, f"has no array {absent[0]!r}")
            return {key: _member(archive, members[key], path, max_member_bytes) for key in wanted}
    except InputError:
        raise
    except zipfile.BadZipFile:
        problem = "is not an .npz file (not a zip archive, or a truncated one)"
        raise InputError(path, problem) from None
    except (OSError, EOFError, ValueError, zlib.error, NotImplementedError) as error:
        raise InputError(path, f"is damaged ({type(error).__name__}: {error})") from None


_HEADER_READERS = {
    (1, 0): np.lib.format.read_array_header_1_0,
    (2, 0): np.lib.format.read_array_header_2_0,
}


def _member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path, max_bytes: int) -> NDArray:
    name = info.filename.removesuffix(".npy")
    with archive.open(info) as stream:
        try:
            version = np.lib.format.read_magic(stream)
            reader = _HEADER_READERS.get(version)
            if reader is None:
                raise ValueError(f".npy format version {version} is not read here")
            shape, fortran, dtype = reader(stream)
        except (ValueError, EOFError) as error:
            raise InputError(path, f"'{name}' is not an array ({error})") from None
        if dtype.hasobject:
            raise InputError(path, f"'{name}' holds Python objects, not numbers")
        declared = math.prod(shape) * dtype.itemsize
        if declared > max_bytes:
            raise InputError(
                path, f"'{name}' declares {declared:,} bytes ({shape}), more than {max_bytes:,}"
            )
        header = stream.tell()
        if header + declared > info.file_size:
            raise InputError(
                path,
                f"'{name}' is truncated: its header declares {declared:,} bytes of data, the "
                f"archive holds {max(info.file_size - header, 0):,}",
            )
        data = stream.read(declared)
    array = np.frombuffer(data, dtype=dtype)
    order = "F" if fortran else "C"
    return array.reshape(shape, order=order).copy()
