"""The JSON manifest that names a synthesis folder's kind: a result or a motion store."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.core import json_limits
from pipeline.core.errors import InputError


def read_manifest(folder: Path, name: str, kind: str, format_: str, version: int) -> dict[str, Any]:
    """``folder / name`` as a JSON object of ``"format": format_`` and ``"version": version``.

    Raises
    ------
    InputError
        No such file (naming ``folder`` as not a ``kind``), not valid JSON, another format or
        another version.
    """
    path = folder / name
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(folder, f"not a {kind} (no {name})") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(path, f"not readable JSON ({error})") from None
    manifest = json_limits.loads(text, path)
    if not isinstance(manifest, dict) or manifest.get("format") != format_:
        raise InputError(path, f"not a {kind} (format is not {format_!r})")
    if manifest.get("version") != version:
        found = manifest.get("version")
        raise InputError(path, f"{kind} version {found!r}, this program reads {version}")
    return manifest
