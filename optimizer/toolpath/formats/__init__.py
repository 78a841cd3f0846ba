"""Toolpath formats: JSON (the API's), LinuxCNC G-code and DXF, all read into a Program.

>>> from optimizer.toolpath.formats import parse_toolpath
>>> doc = '{"degree": 1, "control_points": [[0, 0], [10, 0]]}'
>>> parse_toolpath(doc, "json").segments[0].curve.length
10.0
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from optimizer.errors import ToolpathError
from optimizer.toolpath.formats.dxf import read_dxf
from optimizer.toolpath.formats.gcode import read_gcode
from optimizer.toolpath.formats.json_format import program_to_json, read_json
from optimizer.toolpath.program import Program

__all__ = [
    "FORMATS",
    "SUFFIXES",
    "load_toolpath",
    "parse_toolpath",
    "program_to_json",
    "read_dxf",
    "read_gcode",
    "read_json",
]

logger = logging.getLogger(__name__)

#: Largest file the readers accept, bytes (a guard for the service).
MAX_BYTES = 64 * 1024 * 1024


def _gcode_from(data: str | bytes, name: str) -> Program:
    if isinstance(data, (bytes, bytearray)):
        try:
            text = bytes(data).decode("utf-8-sig")
        except UnicodeDecodeError:
            # G-code files from older CAM systems are often Latin-1 (accented comments)
            text = bytes(data).decode("latin-1")
    else:
        text = data
    return read_gcode(text, name)


#: Format name -> reader(text_or_bytes, name).
FORMATS: dict[str, Callable[[str | bytes, str], Program]] = {
    "json": read_json,
    "gcode": _gcode_from,
    "dxf": read_dxf,
}
#: File suffix -> format name.
SUFFIXES = {".json": "json", ".ngc": "gcode", ".nc": "gcode", ".gcode": "gcode",
            ".tap": "gcode", ".dxf": "dxf"}


def parse_toolpath(text_or_bytes: str | bytes, fmt: str, name: str = "<request>") -> Program:
    """Read a toolpath from memory.

    Parameters
    ----------
    text_or_bytes : str or bytes
        File content.
    fmt : {"json", "gcode", "dxf"}
        Format of the content.
    name : str
        Name used in error messages and as ``Program.source``.

    Returns
    -------
    Program
        Cutting segments and rapids, in mm.

    Raises
    ------
    ToolpathError
        Unknown format, or anything the reader refuses (with file/line/field).
    """
    reader = FORMATS.get(fmt)
    if reader is None:
        raise ToolpathError(
            f"unknown toolpath format {fmt!r} (expected one of {', '.join(FORMATS)})",
            file=name, field="format",
        )
    if not isinstance(text_or_bytes, (str, bytes, bytearray)):
        raise ToolpathError(f"toolpath content must be text or bytes, got "
                            f"{type(text_or_bytes).__name__}", file=name)
    if len(text_or_bytes) > MAX_BYTES:
        raise ToolpathError(f"toolpath is larger than {MAX_BYTES // 2**20} MiB", file=name)
    program = reader(text_or_bytes, name)
    logger.debug("%s: %d cutting segments, %d non-cutting moves", name,
                 program.n_segments, len(program.rapids))
    return program


def load_toolpath(path: str | Path, fmt: str | None = None) -> Program:
    """Read a toolpath file; the format comes from the suffix unless ``fmt`` is given.

    Parameters
    ----------
    path : str or Path
        ``.json``, ``.ngc``/``.nc``/``.gcode``/``.tap`` or ``.dxf`` file.
    fmt : {"json", "gcode", "dxf"}, optional
        Overrides the suffix.

    Returns
    -------
    Program
        With ``source`` set to the file name.

    Raises
    ------
    ToolpathError
        Missing or unreadable file, unknown suffix, or bad content.
    """
    path = Path(path)
    name = path.name
    if fmt is None:
        fmt = SUFFIXES.get(path.suffix.lower())
        if fmt is None:
            raise ToolpathError(
                f"cannot tell the format from the suffix {path.suffix!r} "
                f"(known: {', '.join(sorted(SUFFIXES))})",
                file=name,
            )
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise ToolpathError(f"file is larger than {MAX_BYTES // 2**20} MiB", file=name)
        data = path.read_bytes()
    except FileNotFoundError:
        raise ToolpathError("file not found", file=str(path)) from None
    except IsADirectoryError:
        raise ToolpathError("is a directory, expected a file", file=str(path)) from None
    except PermissionError:
        raise ToolpathError("permission denied", file=str(path)) from None
    except OSError as exc:
        raise ToolpathError(f"cannot read the file ({exc.strerror or exc})",
                            file=str(path)) from None
    return parse_toolpath(data, fmt, name)
