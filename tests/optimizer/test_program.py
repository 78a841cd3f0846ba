"""Program.fitted: one scale factor and a move in X/Y, on a real LinuxCNC program."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from optimizer.errors import ToolpathError
from optimizer.toolpath.formats import load_toolpath
from optimizer.toolpath.program import Program

LINUXCNC = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"


def _box(program: Program) -> tuple[np.ndarray, np.ndarray]:
    pts = np.vstack([s.curve(np.linspace(*s.curve.domain, 4000))[:, :2]
                     for s in program.segments])
    return pts.min(axis=0), pts.max(axis=0)


def test_fitted_scales_lengths_and_curvature_by_one_factor_and_centres_the_box():
    program = load_toolpath(LINUXCNC / "g6_curva_mazatrol_v1-xy.ngc")
    fitted = program.fitted(1000.0, (600.0, 600.0))
    lo, hi = _box(program)
    k = 1000.0 / float((hi - lo).max())
    flo, fhi = _box(fitted)
    assert float((fhi - flo).max()) == pytest.approx(1000.0, rel=1e-6)
    np.testing.assert_allclose(0.5 * (flo + fhi), [600.0, 600.0], atol=1e-3)
    for a, b in zip(program.segments, fitted.segments, strict=True):
        assert b.curve.length == pytest.approx(k * a.curve.length, rel=1e-9)
        u = np.linspace(*a.curve.domain, 50)[1:-1]
        np.testing.assert_allclose(b.curve.geometry(u).curvature_1_mm,
                                   a.curve.geometry(u).curvature_1_mm / k, rtol=1e-7, atol=1e-12)
        assert b.source_line == a.source_line and b.kind == a.kind
    assert len(fitted.rapids) == len(program.rapids)
    r0, f0 = program.rapids[0], fitted.rapids[0]
    assert f0.start[2:] == r0.start[2:]                      # Z is kept


def test_fitted_rejects_a_bad_extent():
    program = load_toolpath(LINUXCNC / "g6_curva_mazatrol_v1-xy.ngc")
    with pytest.raises(ToolpathError, match="extent"):
        program.fitted(0.0, (600.0, 600.0))
