"""The whole-program figure of an optimization result (`optimizer.plots.plot_optimization`)."""

from __future__ import annotations

from pathlib import Path

import pytest

TOOLPATHS = Path(__file__).resolve().parents[1] / "data" / "linuxcnc"


def test_plot_optimization_of_a_two_segment_program_and_a_foreign_result(tmp_path):
    from optimizer.geometry.examples import arc_nurbs, line_nurbs
    from optimizer.planning.limits import MachineLimits
    from optimizer.planning.pipeline import optimize_program
    from optimizer.plots import plot_optimization
    from optimizer.toolpath.program import Program, Segment

    line = line_nurbs((100.0, 100.0), (400.0, 250.0))
    arc = arc_nurbs((400.0, 250.0), (500.0, 350.0), (500.0, 250.0), clockwise=False)
    program = Program((Segment(line, kind="line"), Segment(arc, kind="arc")), source="two")
    limits = MachineLimits()
    result = optimize_program(program, 0.05, limits)
    png = plot_optimization(program=program, result=result, limits=limits, out_dir=tmp_path,
                            twin=False)
    assert png.name == "optimization.png" and png.stat().st_size > 50_000
    with pytest.raises(ValueError, match="the result has 2 segments, the toolpath 1"):
        plot_optimization(program=Program((Segment(line, kind="line"),)), result=result,
                          limits=limits, out_dir=tmp_path)


def test_plot_optimization_of_a_solver_failed_segment(tmp_path, monkeypatch):
    """g5_curva_delfino_v1_g5 with its end cusp taken as part of the end (as corners within
    0.05 mm of an end once were): solver_failed, and its baselines cannot be planned
    either; the figure is still drawn (without them, the limit panel tall enough for the
    violation)."""
    import optimizer.geometry.corners as corners
    import optimizer.planning.pipeline as pipeline
    from optimizer.planning.limits import MachineLimits
    from optimizer.plots import plot_optimization
    from optimizer.toolpath.formats import load_toolpath

    monkeypatch.setattr(corners, "CORNER_END_MM", 0.05)
    program = load_toolpath(TOOLPATHS / "g5_curva_delfino_v1_g5.ngc")
    result = pipeline.optimize_program(program, 0.05, MachineLimits())
    assert result.status.value == "solver_failed"
    png = plot_optimization(program=program, result=result, limits=MachineLimits(),
                            out_dir=tmp_path, twin=False)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000
