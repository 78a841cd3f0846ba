"""Errors a user can cause, with messages that name what is wrong.

Every error that reaches a user (command line or REST service) derives from
:class:`ContourfeedError`. Its ``str()`` is the whole, clear, one-line message;
the command line prints it and exits 2, the service answers 422 with it.
"""

from __future__ import annotations

__all__ = ["ContourfeedError", "TraceError", "ModelFileError", "MachineParamsError",
           "not_utf8_message"]


class ContourfeedError(Exception):
    """Base class of the errors caused by user input.

    Parameters
    ----------
    message : str
        What is wrong, in words a user understands.
    file : str, optional
        The file (or request part) the problem is in.
    line : int, optional
        1-based line number in ``file``.
    field : str, optional
        The field, column or parameter that is wrong.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.file = file
        self.line = line
        self.field = field
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = ""
        if self.file is not None:
            where = self.file
            if self.line is not None:
                where += f":{self.line}"
            where += ": "
        elif self.line is not None:
            where = f"line {self.line}: "
        field = f"{self.field}: " if self.field else ""
        return f"{where}{field}{self.message}"

    def to_dict(self) -> dict[str, object]:
        """The error as a JSON-ready dict (used by the service's 422 bodies)."""
        return {
            "message": self.message,
            "file": self.file,
            "line": self.line,
            "field": self.field,
            "detail": str(self),
        }


class TraceError(ContourfeedError):
    """A recorded trace file is missing columns, has NaNs, non-uniform time, ..."""


class ModelFileError(ContourfeedError):
    """A model artifact is missing, corrupted or of an unknown kind."""


class MachineParamsError(ContourfeedError):
    """A machine description (JSON) has unknown keys or bad values."""


def not_utf8_message(exc: UnicodeDecodeError) -> str:
    """What to tell a user whose JSON file is not UTF-8: the first byte that is not."""
    return f"not a UTF-8 text (JSON) file: byte {exc.start} is 0x{exc.object[exc.start]:02x}"
