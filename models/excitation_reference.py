"""The shipped identification commands: the reference the default model is trained on.

The identification excitation (``optimizer.excitation.identification_run``)
decides where to lower its feed by comparing sampled accelerations and jerks
with the limits, on values that pass through NURBS evaluation, BLAS dot
products and libm's ``exp``/``log``/``cbrt``: their last bits differ between
CPUs and builds, and one flipped comparison changes the rest of the run. So
the default run's commanded positions are computed once and shipped here as a
small Parquet file; what every machine regenerates is only the twin's answer,
which is bit-reproducible (:mod:`models.twin.detmath`).

File format (Parquet): columns ``x_step_nm``, ``y_step_nm`` (int64, one row
per command period: the first row is the start position, every other row the
change of the commanded position since the previous one, in nanometres; the
positions are their running sums, exact in integers) and the
metadata ``contourfeed.format = excitation/1``,
``contourfeed.sample_period_s``, ``contourfeed.source``. Positions are
quantized to 1 nm (a velocity quantum of 4 um/s at 250 us, 0.2 % of the
slowest feed of the run); ``x_mm = x_nm / 1e6`` is one IEEE division, exact
in its rounding everywhere.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.constants import COMMAND_PERIOD_S
from models.errors import TraceError

__all__ = [
    "DEFAULT_REFERENCE_PATH",
    "ExcitationReference",
    "read_reference",
    "write_reference",
]

#: The default identification run's commands (seed 0, 455,559 samples at 250 us).
DEFAULT_REFERENCE_PATH: Path = (Path(__file__).resolve().parent / "registry" / "excitation"
                                / "identification_seed0.parquet")
_FORMAT = b"excitation/1"
_NM_PER_MM = 1e6


@dataclass(frozen=True, eq=False)
class ExcitationReference:
    """Commanded positions of an identification run.

    Attributes
    ----------
    x_ref_mm, y_ref_mm : ndarray, shape (N,)
        Commanded positions, mm (multiples of 1 nm).
    sample_period_s : float
        Command period, s.
    source : str
        How the commands were made.
    sha256 : str
        Hash of the integer nanometre columns (lengths included): the same on
        every machine that reads the file.
    """

    x_ref_mm: np.ndarray
    y_ref_mm: np.ndarray
    sample_period_s: float
    source: str
    sha256: str

    @property
    def n_samples(self) -> int:
        """Number of command samples."""
        return int(self.x_ref_mm.shape[0])


def _nm(values_mm: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(values_mm, dtype=np.float64) * _NM_PER_MM).astype(np.int64)


def _sha256(x_nm: np.ndarray, y_nm: np.ndarray) -> str:
    h = hashlib.sha256()
    for col in (x_nm, y_nm):
        h.update(np.int64(col.size).tobytes())
        h.update(col.astype("<i8").tobytes())
    return h.hexdigest()


def write_reference(x_ref_mm: np.ndarray, y_ref_mm: np.ndarray, path: str | Path, *,
                    source: str, sample_period_s: float = COMMAND_PERIOD_S) -> Path:
    """Write commanded positions (rounded to 1 nm) in the format of the module docstring."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    x_nm, y_nm = _nm(x_ref_mm), _nm(y_ref_mm)
    table = pa.table({"x_step_nm": np.diff(x_nm, prepend=0),
                      "y_step_nm": np.diff(y_nm, prepend=0)})
    meta = {b"contourfeed.format": _FORMAT,
            b"contourfeed.sample_period_s": repr(float(sample_period_s)).encode(),
            b"contourfeed.source": source.encode()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table.replace_schema_metadata(meta), path, compression="zstd",
                   compression_level=19, use_dictionary=False,
                   column_encoding={"x_step_nm": "DELTA_BINARY_PACKED",
                                    "y_step_nm": "DELTA_BINARY_PACKED"})
    return path


def read_reference(path: str | Path = DEFAULT_REFERENCE_PATH) -> ExcitationReference:
    """Read an excitation reference file.

    Raises
    ------
    TraceError
        Unreadable file, missing column or metadata, wrong format.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    file = str(path)
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise TraceError("excitation reference not found", file=file) from None
    except (OSError, pa.ArrowException) as exc:
        raise TraceError(f"cannot read excitation reference: {exc}".splitlines()[0],
                         file=file) from None
    meta = table.schema.metadata or {}
    if meta.get(b"contourfeed.format") != _FORMAT:
        raise TraceError("not an excitation reference (contourfeed.format is not "
                         "excitation/1)", file=file)
    for name in ("x_step_nm", "y_step_nm"):
        if name not in table.column_names or not pa.types.is_integer(table.column(name).type):
            raise TraceError("missing or not an integer column", file=file, field=name)
    x_nm = np.cumsum(table.column("x_step_nm").to_numpy().astype(np.int64))
    y_nm = np.cumsum(table.column("y_step_nm").to_numpy().astype(np.int64))
    return ExcitationReference(
        x_ref_mm=x_nm / _NM_PER_MM,
        y_ref_mm=y_nm / _NM_PER_MM,
        sample_period_s=float(meta[b"contourfeed.sample_period_s"]),
        source=meta.get(b"contourfeed.source", b"").decode(),
        sha256=_sha256(x_nm, y_nm),
    )
