"""The shared typer application and the error boundary of every command."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from models.errors import ContourfeedError

__all__ = ["ProfileOpt", "ToolpathArg", "app", "echo_json", "user_errors"]

#: The toolpath argument of every command that reads one (formats: optimizer.toolpath.formats).
ToolpathArg = Annotated[
    Path, typer.Argument(help="Toolpath file (.json, .ngc, .nc, .gcode, .tap, .dxf).")
]
#: A timed profile for a toolpath (``simulate``, ``predict``).
ProfileOpt = Annotated[
    Path, typer.Option("--profile", help="Profile JSON, or a whole optimization result.")
]

app = typer.Typer(
    name="contourfeed",
    help="Contour-error-constrained feedrate optimization for CNC machines.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

F = TypeVar("F", bound=Callable[..., Any])


def user_errors(func: F) -> F:
    """Turn errors a user caused into one line on stderr and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except ContourfeedError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(code=2) from None
        except FileNotFoundError as err:
            typer.echo(f"error: {err.filename}: file not found", err=True)
            raise typer.Exit(code=2) from None
        except IsADirectoryError as err:
            typer.echo(f"error: {err.filename}: is a directory, expected a file", err=True)
            raise typer.Exit(code=2) from None
        except PermissionError as err:
            typer.echo(f"error: {err.filename}: permission denied", err=True)
            raise typer.Exit(code=2) from None

    return wrapper  # type: ignore[return-value]


def echo_json(obj: Any) -> None:
    """Print a JSON document to stdout (the machine-readable output of commands)."""
    sys.stdout.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")
