"""Recorded runs: the trace format and the one definition of velocity demand and error.

A trace is what a real machine's CNC would export: commanded and actual axis
positions at a fixed sample period. Columns (all float64, one row per sample):

==============  =====  ==============================================================
column          unit   meaning
==============  =====  ==============================================================
``t_s``         s      sample time, strictly increasing, uniform period
``x_ref_mm``    mm     X position command
``y_ref_mm``    mm     Y position command
``x_mm``        mm     X actual (measured) position
``y_mm``        mm     Y actual (measured) position
``vx_ref_mm_s`` mm/s   derived: X velocity demand, :func:`velocity_demand`
``vy_ref_mm_s`` mm/s   derived: Y velocity demand
``ex_mm``       mm     derived: X following error, :func:`following_error`
``ey_mm``       mm     derived: Y following error
==============  =====  ==============================================================

Files are Parquet (written by :func:`write_trace`, all nine columns, schema
metadata ``contourfeed.sample_period_s`` and ``contourfeed.machine_fingerprint``)
or CSV with a header row. Readers need only the first five columns and derive
the rest; derived columns that are present must agree with the derivation
(to ``POSITION_TOLERANCE_MM`` in position). Extra columns are ignored. Rows are
counted from 1 (the first data row); for CSV the error also names the file line.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict

import numpy as np

from models.constants import COMMAND_PERIOD_S
from models.errors import TraceError

if TYPE_CHECKING:
    import pyarrow as pa

    from models.twin.simulate import TwinRun

__all__ = [
    "ALL_COLUMNS",
    "BASE_COLUMNS",
    "DERIVED_COLUMNS",
    "MAX_TRACE_ROWS",
    "MIN_ROWS",
    "POSITION_TOLERANCE_MM",
    "Trace",
    "axis_signals",
    "following_error",
    "parquet_size_problem",
    "read_trace",
    "velocity_demand",
    "write_trace",
]

logger = logging.getLogger(__name__)

#: Columns every trace file must hold.
BASE_COLUMNS: tuple[str, ...] = ("t_s", "x_ref_mm", "y_ref_mm", "x_mm", "y_mm")
#: Columns derived from the base ones (optional in files, checked when present).
DERIVED_COLUMNS: tuple[str, ...] = ("vx_ref_mm_s", "vy_ref_mm_s", "ex_mm", "ey_mm")
ALL_COLUMNS: tuple[str, ...] = BASE_COLUMNS + DERIVED_COLUMNS
#: Fewest rows a trace may have (a velocity demand needs two samples).
MIN_ROWS: int = 2
#: Position precision assumed of a file when checking its derived columns, mm.
POSITION_TOLERANCE_MM: float = 1e-5
#: Allowed deviation of one time step from the period, relative.
TIME_STEP_TOLERANCE: float = 1e-3

#: Rows a trace may have by default (40e6: 10000 s at 250 us, 1.6 GB of base columns); the
#: service passes its own, smaller cap.
MAX_TRACE_ROWS: int = 40_000_000
#: Bytes per row of a trace in memory beyond which a Parquet file is refused from its
#: metadata: the nine float64 columns plus room for extra columns and encodings.
_MAX_BYTES_PER_ROW = 16 * len(("t_s", "x_ref_mm", "y_ref_mm", "x_mm", "y_mm",
                               "vx_ref_mm_s", "vy_ref_mm_s", "ex_mm", "ey_mm"))

_META_PERIOD = b"contourfeed.sample_period_s"
_META_FINGERPRINT = b"contourfeed.machine_fingerprint"
_META_FORMAT = b"contourfeed.format"
_FORMAT = b"trace/1"


def velocity_demand(ref_mm: np.ndarray, period_s: float) -> np.ndarray:
    """Velocity demand from sampled position commands (backward difference).

    ``v[k] = (r[k] - r[k-1]) / T`` for ``k >= 1`` and ``v[0] = 0`` (a run
    starts at rest). This is the single definition the whole project uses.

    Parameters
    ----------
    ref_mm : ndarray, shape (N,)
        Position commands, mm.
    period_s : float
        Sample period T, s.

    Returns
    -------
    ndarray, shape (N,)
        Velocity demand, mm/s.

    Examples
    --------
    >>> velocity_demand(np.array([0.0, 0.5, 1.5]), 0.5)
    array([0., 1., 2.])
    """
    r = np.asarray(ref_mm, dtype=np.float64)
    v = np.zeros_like(r)
    v[1:] = np.diff(r) / period_s
    return v


def following_error(ref_mm: np.ndarray, actual_mm: np.ndarray) -> np.ndarray:
    """Following error ``e = ref - actual``, mm (the project's one definition).

    Parameters
    ----------
    ref_mm, actual_mm : ndarray, shape (N,)
        Commanded and actual positions, mm.

    Returns
    -------
    ndarray, shape (N,)
    """
    return np.asarray(ref_mm, dtype=np.float64) - np.asarray(actual_mm, dtype=np.float64)


def axis_signals(
    x_ref_mm: np.ndarray,
    y_ref_mm: np.ndarray,
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    sample_period_s: float = COMMAND_PERIOD_S,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Model inputs and targets of both axes from commanded and measured positions.

    Returns ``(u_x mm/s, e_x mm, u_y mm/s, e_y mm)`` with the project's one
    definition of velocity demand and following error (:func:`velocity_demand`,
    :func:`following_error`); each array has the shape (N,) of the positions.
    """
    return (velocity_demand(x_ref_mm, sample_period_s), following_error(x_ref_mm, x_mm),
            velocity_demand(y_ref_mm, sample_period_s), following_error(y_ref_mm, y_mm))


class _Where(TypedDict):
    """``file`` and ``line`` keyword arguments of :class:`TraceError`."""

    file: str | None
    line: int | None


def _where(file: str | None, row0: int | None, csv: bool) -> _Where:
    line = row0 + 2 if (csv and row0 is not None) else None
    return {"file": file, "line": line}


def _validate(columns: Mapping[str, np.ndarray], file: str | None = None,
              csv: bool = False) -> None:
    """Check base columns (and derived ones present); raise TraceError naming the spot."""
    n = None
    for name in BASE_COLUMNS:
        arr = columns[name]
        if arr.ndim != 1:
            raise TraceError(f"must be 1-D, got shape {arr.shape}", field=name, file=file)
        if n is None:
            n = arr.shape[0]
        elif arr.shape[0] != n:
            raise TraceError(f"has {arr.shape[0]} rows, t_s has {n}", field=name, file=file)
    assert n is not None
    if n < MIN_ROWS:
        raise TraceError(f"too few rows: {n}, need at least {MIN_ROWS}", file=file)
    for name in (c for c in ALL_COLUMNS if c in columns):
        arr = columns[name]
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            r = int(bad[0])
            raise TraceError(f"value {float(arr[r])} at row {r + 1} is not finite",
                             field=name, **_where(file, r, csv))
    t = columns["t_s"]
    dt = np.diff(t)
    _check_duplicates(dt, file, csv)
    bad = np.flatnonzero(dt <= 0.0)
    if bad.size:
        r = int(bad[0]) + 1
        raise TraceError(
            f"time is not increasing at row {r + 1} ({float(t[r - 1]):.9g} s -> "
            f"{float(t[r]):.9g} s)", field="t_s", **_where(file, r, csv))
    period = float(np.median(dt))
    bad = np.flatnonzero(np.abs(dt - period) > TIME_STEP_TOLERANCE * period)
    if bad.size:
        r = int(bad[0]) + 1
        raise TraceError(
            f"time is not uniform at row {r + 1}: step {dt[r - 1]:.9g} s, period {period:.9g} s",
            field="t_s", **_where(file, r, csv))
    period = (float(t[-1]) - float(t[0])) / (n - 1)
    derived = _derive(columns, period)
    tol_v = 2.0 * POSITION_TOLERANCE_MM / period
    for name, tol in zip(DERIVED_COLUMNS, (tol_v, tol_v, POSITION_TOLERANCE_MM,
                                           POSITION_TOLERANCE_MM), strict=True):
        if name not in columns:
            continue
        given, want = columns[name], derived[name]
        dev = np.abs(given - want) > tol + 1e-9 * np.abs(want)
        if name in ("vx_ref_mm_s", "vy_ref_mm_s"):
            dev[0] = abs(given[0]) > tol   # v[0] = 0 by definition
        bad = np.flatnonzero(dev)
        if bad.size:
            r = int(bad[0])
            raise TraceError(
                f"inconsistent with the base columns at row {r + 1}: {given[r]:.9g}, "
                f"expected {want[r]:.9g}", field=name, **_where(file, r, csv))


def _check_duplicates(dt: np.ndarray, file: str | None, csv: bool) -> None:
    """One message for rows that repeat the time of the row before (a common export fault)."""
    dup = np.flatnonzero(dt == 0.0)
    if dup.size == 0:
        return
    r = int(dup[0]) + 1
    raise TraceError(
        f"{dup.size} duplicate row(s) with the time of the row before, the first at row "
        f"{r + 1}: export one row per sample, or drop the repeated rows (keep the first of "
        "each time)", field="t_s", **_where(file, r, csv))


def _derive(columns: Mapping[str, np.ndarray], period: float) -> dict[str, np.ndarray]:
    return {
        "vx_ref_mm_s": velocity_demand(columns["x_ref_mm"], period),
        "vy_ref_mm_s": velocity_demand(columns["y_ref_mm"], period),
        "ex_mm": following_error(columns["x_ref_mm"], columns["x_mm"]),
        "ey_mm": following_error(columns["y_ref_mm"], columns["y_mm"]),
    }


def _frozen(values: object, name: str) -> np.ndarray:
    try:
        arr = np.array(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TraceError(f"not numeric: {exc}", field=name) from None
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class Trace:
    """A recorded run: commanded and actual positions at a uniform sample period.

    Parameters
    ----------
    t_s, x_ref_mm, y_ref_mm, x_mm, y_mm : array_like, shape (N,)
        Sample times (s, uniform, increasing), commanded and actual positions (mm).
        Stored as read-only float64 arrays.
    machine_fingerprint : str, optional
        :meth:`MachineParams.fingerprint` of the twin that produced it, if known.

    Raises
    ------
    TraceError
        Fewer than ``MIN_ROWS`` rows, unequal lengths, NaN/inf, non-increasing
        or non-uniform time.
    """

    t_s: np.ndarray
    x_ref_mm: np.ndarray
    y_ref_mm: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    machine_fingerprint: str | None = None

    def __post_init__(self) -> None:
        for name in BASE_COLUMNS:
            object.__setattr__(self, name, _frozen(getattr(self, name), name))
        _validate({name: getattr(self, name) for name in BASE_COLUMNS})

    @property
    def n_samples(self) -> int:
        """Number of rows."""
        return int(self.t_s.shape[0])

    @property
    def sample_period_s(self) -> float:
        """Sample period, s: ``(t[-1] - t[0]) / (N - 1)``."""
        return (float(self.t_s[-1]) - float(self.t_s[0])) / (self.n_samples - 1)

    @cached_property
    def vx_ref_mm_s(self) -> np.ndarray:
        """X velocity demand, mm/s, :func:`velocity_demand`."""
        return velocity_demand(self.x_ref_mm, self.sample_period_s)

    @cached_property
    def vy_ref_mm_s(self) -> np.ndarray:
        """Y velocity demand, mm/s."""
        return velocity_demand(self.y_ref_mm, self.sample_period_s)

    @cached_property
    def ex_mm(self) -> np.ndarray:
        """X following error ``x_ref_mm - x_mm``, mm."""
        return following_error(self.x_ref_mm, self.x_mm)

    @cached_property
    def ey_mm(self) -> np.ndarray:
        """Y following error ``y_ref_mm - y_mm``, mm."""
        return following_error(self.y_ref_mm, self.y_mm)

    def columns(self) -> dict[str, np.ndarray]:
        """All nine columns by name, in :data:`ALL_COLUMNS` order."""
        return {name: getattr(self, name) for name in ALL_COLUMNS}

    @classmethod
    def from_run(cls, x_ref_mm: np.ndarray, y_ref_mm: np.ndarray, run: TwinRun, *,
                 t0_s: float = 0.0) -> Trace:
        """The trace of a twin run on the given commands.

        Parameters
        ----------
        x_ref_mm, y_ref_mm : ndarray, shape (N,)
            The commands the run was simulated on, mm.
        run : TwinRun
            Output of :func:`models.twin.simulate_machine`.
        t0_s : float
            Time of the first sample, s.

        Returns
        -------
        Trace
            ``t_s = t0_s + k * run.command_period_s``; carries the run's fingerprint.
        """
        n = run.x_mm.shape[0]
        if np.shape(x_ref_mm) != (n,) or np.shape(y_ref_mm) != (n,):
            raise ValueError("reference arrays must match the run's length")
        t = t0_s + np.arange(n) * run.command_period_s
        return cls(t, x_ref_mm, y_ref_mm, run.x_mm, run.y_mm,
                   machine_fingerprint=run.machine_fingerprint)


def write_trace(trace: Trace, path: str | Path) -> Path:
    """Write a trace with all nine columns: Parquet, or CSV for a ``.csv`` suffix.

    Parquet files carry schema metadata: format version, sample period and,
    if known, the machine fingerprint. CSV values are written in full precision.

    Parameters
    ----------
    trace : Trace
    path : str or Path

    Returns
    -------
    Path
        The written path.
    """
    import pyarrow as pa

    path = Path(path)
    table = pa.table({name: pa.array(arr) for name, arr in trace.columns().items()})
    if path.suffix.lower() == ".csv":
        import pyarrow.csv as pacsv

        pacsv.write_csv(table, path)
        return path
    import pyarrow.parquet as pq

    meta = {_META_FORMAT: _FORMAT, _META_PERIOD: repr(trace.sample_period_s).encode()}
    if trace.machine_fingerprint is not None:
        meta[_META_FINGERPRINT] = trace.machine_fingerprint.encode()
    pq.write_table(table.replace_schema_metadata(meta), path)
    return path


def _first_bad_value(values: list[object]) -> tuple[int, object]:
    for r, v in enumerate(values):
        if v is None:
            return r, v
        try:
            float(v)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return r, v
    return -1, None


def read_trace(path: str | Path, *, max_rows: int = MAX_TRACE_ROWS) -> Trace:
    """Read a trace from Parquet (``.parquet``, ``.pq``) or CSV (``.csv``).

    Parameters
    ----------
    path : str or Path
    max_rows : int
        Most rows accepted. A Parquet file is refused from its metadata
        (:func:`parquet_size_problem`) before any data is read, then read one
        row group at a time; a CSV file is read in blocks and refused as soon
        as it passes the cap.

    Returns
    -------
    Trace

    Raises
    ------
    TraceError
        Unreadable file or unknown suffix; a missing column; a non-numeric,
        empty, NaN or infinite value; non-increasing or non-uniform time; too
        few rows; derived columns inconsistent with the base ones. The message
        names the file, the column and the row.
    """
    import pyarrow as pa

    path = Path(path)
    file = str(path)
    suffix = path.suffix.lower()
    csv = suffix == ".csv"
    if suffix not in (".csv", ".parquet", ".pq"):
        raise TraceError(f"unsupported trace format {path.suffix!r}: use .parquet or .csv",
                         file=file)
    try:
        if csv:

            table = _read_csv_bounded(path, max_rows)
        else:
            table = _read_parquet_bounded(path, max_rows)
    except FileNotFoundError:
        raise TraceError("cannot read trace file: no such file", file=file) from None
    except (OSError, pa.ArrowException) as exc:
        raise TraceError(_without_path(f"cannot read trace file: {exc}".splitlines()[0], path),
                         file=file) from None
    except _TooManyRows as exc:
        raise TraceError(str(exc), file=file) from None
    missing = [c for c in BASE_COLUMNS if c not in table.column_names]
    if missing:
        raise TraceError(f"missing column(s) {', '.join(missing)}; a trace needs "
                         f"{', '.join(BASE_COLUMNS)}", file=file, field=missing[0])
    columns: dict[str, np.ndarray] = {}
    for name in ALL_COLUMNS:
        if name not in table.column_names:
            continue
        col = table.column(name)
        numeric = pa.types.is_floating(col.type) or pa.types.is_integer(col.type)
        if not numeric or col.null_count:
            r, v = _first_bad_value(col.to_pylist())
            what = "empty or NaN value" if v is None else f"non-numeric value {v!r}"
            if r < 0:
                raise TraceError(f"column type {col.type} is not numeric", file=file,
                                 field=name)
            raise TraceError(f"{what} at row {r + 1}", field=name, **_where(file, r, csv))
        columns[name] = col.to_numpy().astype(np.float64, copy=False)
    _validate(columns, file=file, csv=csv)
    meta = table.schema.metadata or {}
    if _META_PERIOD in meta:
        stored = float(meta[_META_PERIOD])
        n = columns["t_s"].shape[0]
        actual = (columns["t_s"][-1] - columns["t_s"][0]) / (n - 1)
        if abs(stored - actual) > TIME_STEP_TOLERANCE * actual:
            raise TraceError(f"metadata sample period {stored:g} s disagrees with t_s "
                             f"({actual:g} s)", file=file, field="t_s")
    fingerprint = meta.get(_META_FINGERPRINT)
    logger.debug("read trace %s: %d rows", file, columns["t_s"].shape[0])
    return Trace(columns["t_s"], columns["x_ref_mm"], columns["y_ref_mm"], columns["x_mm"],
                 columns["y_mm"],
                 machine_fingerprint=fingerprint.decode() if fingerprint else None)


class _TooManyRows(Exception):
    """A trace file beyond ``max_rows`` (or its metadata's size bound)."""


def _without_path(message: str, path: Path) -> str:
    """``message`` with the file's directories left out (a message names the file only)."""
    for spelled in sorted({str(path.resolve()), str(path.absolute()), str(path)}, key=len,
                          reverse=True):
        if spelled != path.name:
            message = message.replace(spelled, path.name)
    return message


def parquet_size_problem(metadata: object, max_rows: int) -> str | None:
    """Why a Parquet file is too large to read as a trace, from its metadata alone.

    Parameters
    ----------
    metadata : pyarrow.parquet.FileMetaData
        The footer (``ParquetFile(path).metadata``): row count, row groups
        and their uncompressed sizes.
    max_rows : int
        Most rows accepted.

    Returns
    -------
    str or None
        The message, or None when the declared rows and sizes are within the caps.
        A compressed file of a few hundred kilobytes can declare billions of
        rows (a decompression bomb): nothing of it is decompressed here.
    """
    num_rows = int(metadata.num_rows)  # type: ignore[attr-defined]
    if num_rows > max_rows:
        return (f"the trace has {num_rows} rows, at most {max_rows} are accepted "
                f"({max_rows * 250e-6:.0f} s at 250 us)")
    groups = int(metadata.num_row_groups)  # type: ignore[attr-defined]
    row_group = metadata.row_group  # type: ignore[attr-defined]
    uncompressed = sum(int(row_group(i).total_byte_size) for i in range(groups))
    bound = max(num_rows, MIN_ROWS) * _MAX_BYTES_PER_ROW + (1 << 20)
    if uncompressed > bound:
        return (f"the trace's columns take {uncompressed / 2**20:.0f} MiB uncompressed for "
                f"{num_rows} rows; at most {bound / 2**20:.0f} MiB are accepted (only the "
                f"columns {', '.join(ALL_COLUMNS)} are read)")
    return None


def _read_parquet_bounded(path: Path, max_rows: int) -> pa.Table:
    """The trace columns of a Parquet file, refused from the metadata, read by row group."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    with pq.ParquetFile(path) as parquet:
        problem = parquet_size_problem(parquet.metadata, max_rows)
        if problem is not None:
            raise _TooManyRows(problem)
        names = set(parquet.schema_arrow.names)
        wanted = [name for name in ALL_COLUMNS if name in names] or None
        tables = []
        rows = 0
        for index in range(parquet.num_row_groups):
            group = parquet.read_row_group(index, columns=wanted)
            rows += group.num_rows
            if rows > max_rows:  # the footer lied about the row count
                raise _TooManyRows(f"the trace has more than {max_rows} rows")
            tables.append(group)
        schema = parquet.schema_arrow
    if not tables:
        return pa.table({name: pa.array([], type=schema.field(name).type)
                         for name in (wanted or [])}).replace_schema_metadata(schema.metadata)
    table = pa.concat_tables(tables)
    return table.replace_schema_metadata(schema.metadata)


def _read_csv_bounded(path: Path, max_rows: int) -> pa.Table:
    """A CSV trace read block by block, refused once it passes ``max_rows``."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    batches = []
    rows = 0
    with pacsv.open_csv(path) as reader:
        schema = reader.schema
        for batch in reader:
            rows += batch.num_rows
            if rows > max_rows:
                raise _TooManyRows(f"the trace has more than {max_rows} rows, at most "
                                   f"{max_rows} are accepted ({max_rows * 250e-6:.0f} s at 250 us)")
            batches.append(batch)
    return pa.Table.from_batches(batches, schema=schema)
