"""Trace files: definitions, Parquet/CSV round trips, and errors naming file, column, row."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from models.errors import TraceError
from models.traces import (
    ALL_COLUMNS,
    BASE_COLUMNS,
    Trace,
    following_error,
    read_trace,
    velocity_demand,
    write_trace,
)
from models.twin import MachineParams, simulate_machine

T = 250e-6


def _trace(n: int = 400, seed: int = 0) -> Trace:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T
    x_ref = 100.0 + 40.0 * np.sin(2 * np.pi * 3.0 * t)
    y_ref = 50.0 * t ** 2
    return Trace(t, x_ref, y_ref, x_ref - rng.normal(0, 0.01, n), y_ref - rng.normal(0, 0.01, n))


def _write_csv(path: Path, columns: dict[str, list[str]]) -> Path:
    names = list(columns)
    rows = zip(*columns.values(), strict=True)
    path.write_text(",".join(names) + "\n" + "".join(",".join(r) + "\n" for r in rows))
    return path


def _csv_columns(trace: Trace, names: tuple[str, ...] = BASE_COLUMNS) -> dict[str, list[str]]:
    return {name: [repr(float(v)) for v in getattr(trace, name)] for name in names}


def test_velocity_demand_and_following_error_definitions() -> None:
    r = np.array([1.0, 1.0, 1.5, 2.5])
    np.testing.assert_array_equal(velocity_demand(r, 0.5), [0.0, 0.0, 1.0, 2.0])
    np.testing.assert_array_equal(following_error(r, np.array([0.5, 1.0, 2.0, 2.5])),
                                  [0.5, 0.0, -0.5, 0.0])
    tr = _trace()
    np.testing.assert_array_equal(tr.vx_ref_mm_s, velocity_demand(tr.x_ref_mm, T))
    np.testing.assert_array_equal(tr.ey_mm, tr.y_ref_mm - tr.y_mm)
    assert tr.sample_period_s == pytest.approx(T, rel=1e-12)
    assert tr.vy_ref_mm_s[0] == 0.0


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_round_trip_keeps_all_nine_columns_exactly(tmp_path: Path, suffix: str) -> None:
    tr = Trace(*(getattr(_trace(), c) for c in BASE_COLUMNS), machine_fingerprint="abc123")
    path = write_trace(tr, tmp_path / f"run{suffix}")
    if suffix == ".parquet":
        table = pq.read_table(path)
        assert tuple(table.column_names) == ALL_COLUMNS
        meta = table.schema.metadata
        assert float(meta[b"contourfeed.sample_period_s"]) == pytest.approx(T)
        assert meta[b"contourfeed.machine_fingerprint"] == b"abc123"
    back = read_trace(path)
    for name in ALL_COLUMNS:
        np.testing.assert_array_equal(getattr(back, name), getattr(tr, name), err_msg=name)
    assert back.machine_fingerprint == ("abc123" if suffix == ".parquet" else None)


def test_five_column_csv_gets_its_derived_columns(tmp_path: Path) -> None:
    tr = _trace()
    path = _write_csv(tmp_path / "cnc.csv", _csv_columns(tr))
    back = read_trace(path)
    np.testing.assert_allclose(back.vx_ref_mm_s, tr.vx_ref_mm_s, atol=1e-9)
    np.testing.assert_allclose(back.ex_mm, tr.ex_mm, atol=1e-12)


def test_trace_from_a_twin_run(tmp_path: Path) -> None:
    params = MachineParams.default()
    t = np.arange(2000) * T
    xr, yr = 20.0 * t ** 2, 30.0 * t
    run = simulate_machine(params, xr, yr)
    tr = Trace.from_run(xr, yr, run, t0_s=1.0)
    assert tr.machine_fingerprint == params.fingerprint()
    assert tr.t_s[0] == 1.0 and tr.sample_period_s == pytest.approx(T)
    np.testing.assert_array_equal(tr.ex_mm, xr - run.x_mm)
    assert read_trace(write_trace(tr, tmp_path / "t.parquet")).machine_fingerprint == \
        params.fingerprint()


def test_trace_arrays_are_read_only() -> None:
    tr = _trace()
    with pytest.raises(ValueError):
        tr.x_mm[0] = 1.0


def _bad_csv(tmp_path: Path, column: str, row: int, value: str) -> Path:
    cols = _csv_columns(_trace(50))
    cols[column][row - 1] = value
    return _write_csv(tmp_path / "bad.csv", cols)


@pytest.mark.parametrize(
    ("column", "row", "value", "message"),
    [
        ("x_mm", 7, "abc", "non-numeric value 'abc' at row 7"),
        ("y_ref_mm", 3, "", "empty or NaN value at row 3"),
        ("y_mm", 5, "nan", "empty or NaN value at row 5"),
        ("x_ref_mm", 9, "inf", "at row 9 is not finite"),
        ("t_s", 12, "0.0001", "time is not increasing at row 12"),
        ("t_s", 20, repr(19 * T + 0.3 * T), "time is not uniform at row 20"),
    ],
)
def test_bad_csv_values_name_file_column_row_and_line(tmp_path: Path, column: str, row: int,
                                                      value: str, message: str) -> None:
    path = _bad_csv(tmp_path, column, row, value)
    with pytest.raises(TraceError) as info:
        read_trace(path)
    err = info.value
    assert message in err.message
    assert err.field == column and err.file == str(path) and err.line == row + 1
    assert str(err).startswith(f"{path}:{row + 1}: {column}: ")


def test_missing_sample_is_a_non_uniform_time_error(tmp_path: Path) -> None:
    tr = _trace(100)
    keep = np.ones(100, dtype=bool)
    keep[40] = False
    cols = {c: [repr(float(v)) for v in getattr(tr, c)[keep]] for c in BASE_COLUMNS}
    with pytest.raises(TraceError, match="not uniform at row 41"):  # first row after the gap
        read_trace(_write_csv(tmp_path / "gap.csv", cols))


def test_missing_columns_are_listed(tmp_path: Path) -> None:
    cols = _csv_columns(_trace(10))
    del cols["y_mm"], cols["x_ref_mm"]
    with pytest.raises(TraceError, match="missing column.s. x_ref_mm, y_mm") as info:
        read_trace(_write_csv(tmp_path / "m.csv", cols))
    assert info.value.field == "x_ref_mm"


def test_too_few_rows(tmp_path: Path) -> None:
    with pytest.raises(TraceError, match="too few rows: 1"):
        read_trace(_write_csv(tmp_path / "one.csv", _csv_columns(_trace(1))))


def test_inconsistent_derived_columns_are_caught(tmp_path: Path) -> None:
    tr = _trace(60)
    cols = _csv_columns(tr, ALL_COLUMNS)
    cols["ex_mm"][30] = repr(float(tr.ex_mm[30]) + 0.01)
    with pytest.raises(TraceError, match="inconsistent .* row 31") as info:
        read_trace(_write_csv(tmp_path / "d.csv", cols))
    assert info.value.field == "ex_mm" and info.value.line == 32
    # a central-difference velocity (another definition) is refused too
    cols = _csv_columns(tr, ALL_COLUMNS)
    cols["vx_ref_mm_s"] = [repr(float(v)) for v in np.gradient(tr.x_ref_mm, T)]
    with pytest.raises(TraceError, match="inconsistent") as info:
        read_trace(_write_csv(tmp_path / "v.csv", cols))
    assert info.value.field == "vx_ref_mm_s"


def test_parquet_errors(tmp_path: Path) -> None:
    tr = _trace(30)
    cols = {c: pa.array(getattr(tr, c)) for c in BASE_COLUMNS}
    cols["x_mm"] = pa.array([str(v) for v in tr.x_mm[:-1]] + ["oops"])
    path = tmp_path / "s.parquet"
    pq.write_table(pa.table(cols), path)
    with pytest.raises(TraceError, match="non-numeric value 'oops' at row 30") as info:
        read_trace(path)
    assert info.value.field == "x_mm" and info.value.line is None
    values = tr.y_mm.copy()
    values[4] = np.nan
    cols = {c: pa.array(getattr(tr, c)) for c in BASE_COLUMNS}
    cols["y_mm"] = pa.array(values)
    pq.write_table(pa.table(cols), path)
    with pytest.raises(TraceError, match="row 5 is not finite"):
        read_trace(path)
    # a stored period that disagrees with the times
    table = pa.table({c: pa.array(getattr(tr, c)) for c in BASE_COLUMNS})
    pq.write_table(table.replace_schema_metadata({b"contourfeed.sample_period_s": b"0.001"}),
                   path)
    with pytest.raises(TraceError, match="metadata sample period"):
        read_trace(path)


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(TraceError, match="no such file") as info:
        read_trace(tmp_path / "absent.parquet")
    assert info.value.file == str(tmp_path / "absent.parquet")
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"this is not parquet")
    with pytest.raises(TraceError, match="cannot read trace file"):
        read_trace(junk)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(TraceError, match="cannot read trace file"):
        read_trace(empty)
    with pytest.raises(TraceError, match="unsupported trace format"):
        read_trace(tmp_path / "trace.xlsx")


def test_constructor_validates() -> None:
    t = np.arange(5) * T
    with pytest.raises(TraceError, match="has 4 rows"):
        Trace(t, t, t, t, t[:4])
    with pytest.raises(TraceError, match="not increasing"):
        Trace(t[::-1], t, t, t, t)
    with pytest.raises(TraceError, match="not finite"):
        Trace(t, t, t, np.full(5, np.nan), t)


def test_duplicate_rows_give_one_message_with_the_count_and_a_hint(tmp_path: Path) -> None:
    tr = _trace(100)
    rows = list(range(100))
    for r in (70, 30, 10):   # three rows exported twice
        rows.insert(r + 1, r)
    cols = {c: [repr(float(getattr(tr, c)[r])) for r in rows] for c in BASE_COLUMNS}
    path = _write_csv(tmp_path / "dup.csv", cols)
    with pytest.raises(TraceError) as info:
        read_trace(path)
    err = info.value
    assert err.message.startswith("3 duplicate row(s) with the time of the row before, "
                                  "the first at row 12")
    assert "drop the repeated rows" in err.message
    assert err.field == "t_s" and err.line == 13
    assert "np.float64" not in str(err)


def test_time_going_back_names_plain_numbers() -> None:
    t = np.arange(5) * T
    t[3] = t[1]
    with pytest.raises(TraceError, match=r"row 4 \(0.0005 s -> 0.00025 s\)") as info:
        Trace(t, t, t, t, t)
    assert "np.float64" not in str(info.value)
