"""JSON read with limits: numbers that fit a float, nesting a person would write.

``json.loads`` takes a 400-digit integer (and ``float()`` then overflows), refuses a 5000-digit
one with a ``ValueError`` of its own, reads ``1e400`` as infinity and recurses until Python's
stack runs out on 100,000 ``[``. :func:`loads` turns each into one
:class:`~pipeline.core.errors.InputError` naming the file.
"""

from __future__ import annotations

import json
import math
import os
import re
from typing import Any

import numpy as np

from pipeline.core.errors import InputError

__all__ = ["MAX_DEPTH", "MAX_NUMBER_CHARS", "loads"]

#: Digits (and sign, point, exponent) a number may take: a float64 needs 24 at most.
MAX_NUMBER_CHARS = 40
#: Brackets and braces nested deeper than this are refused.
MAX_DEPTH = 64


class _Refused(ValueError):
    pass


def loads(text: str, source: str | os.PathLike[str] | None, *, allow_nan: bool = False) -> Any:
    """Parse ``text`` (from the file ``source``) as JSON, within the limits above.

    ``allow_nan`` admits ``NaN`` and ``Infinity`` (which some detectors' tools write for a
    missing point); the project's own files never hold them.

    Raises
    ------
    InputError
        Not JSON (with the line and column), a number too long or not finite, or nesting deeper
        than :data:`MAX_DEPTH`.
    """
    depth = _max_depth(text)
    if depth > MAX_DEPTH:
        raise InputError(source, f"nests {depth} levels deep (at most {MAX_DEPTH})")
    try:
        constant = float if allow_nan else _constant
        number = _bounded_float if allow_nan else _float
        return json.loads(text, parse_int=_integer, parse_float=number, parse_constant=constant)
    except _Refused as refused:
        raise InputError(source, str(refused)) from None
    except json.JSONDecodeError as error:
        raise InputError(
            source, f"not valid JSON: {error.msg} at line {error.lineno} column {error.colno}"
        ) from None
    except (ValueError, RecursionError) as error:
        raise InputError(source, f"not valid JSON ({type(error).__name__})") from None


def _integer(text: str) -> int:
    if len(text) > MAX_NUMBER_CHARS:
        raise _Refused(f"holds a number of {len(text)} digits (at most {MAX_NUMBER_CHARS})")
    return int(text)


def _float(text: str) -> float:
    if len(text) > MAX_NUMBER_CHARS:
        raise _Refused(f"holds a number of {len(text)} characters (at most {MAX_NUMBER_CHARS})")
    value = float(text)
    if not math.isfinite(value):
        raise _Refused(f"holds the number {text[:20]}, beyond a float's range")
    return value


def _bounded_float(text: str) -> float:
    if len(text) > MAX_NUMBER_CHARS:
        raise _Refused(f"holds a number of {len(text)} characters (at most {MAX_NUMBER_CHARS})")
    return float(text)


def _constant(text: str) -> float:
    raise _Refused(f"holds {text}, which is not a number JSON allows")


def _max_depth(text: str) -> int:
    """The deepest nesting of ``[`` and ``{`` outside strings (whole-array, no recursion)."""
    bare = _STRING.sub('""', text).encode("utf-8", "replace")
    codes = np.frombuffer(bare, dtype=np.uint8)
    steps = np.isin(codes, _OPEN).astype(np.int32) - np.isin(codes, _CLOSE).astype(np.int32)
    return int(np.cumsum(steps).max(initial=0))


_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_OPEN = np.frombuffer(b"[{", dtype=np.uint8)
_CLOSE = np.frombuffer(b"]}", dtype=np.uint8)
