"""trackagent.viewers.plots: the sweep trade-off plot and per-object run plots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image
from trackagent.viewers.plots import plot_run, plot_sweep, run_plot_name

from trackagent.eval.sweep import SweepRow
from trackagent.score.records import RecordRow


def _png_ok(path):
    """A PNG of a figure's size with something drawn on it: several colours (the axes, the lines or
    bars, the text), not a blank or one-colour canvas."""
    with Image.open(path) as im:
        assert im.format == "PNG"
        w, h = im.size
        px = np.asarray(im.convert("RGB"))
    assert w >= 400 and h >= 250
    inked = (px < 230).any(-1).mean()  # pixels darker than the white background
    colours = len(np.unique(px.reshape(-1, 3)[::7], axis=0))
    assert 0.01 < inked < 0.9 and colours > 20, (inked, colours)
    return w, h


def _sweep_rows():
    rows = [SweepRow(f"visibility:10,{m:g}", "visibility", {"vis_tau": 10.0, "vis_min": m},
                     70 + 30 * m, 85 + 10 * m, int(100 * m), 500, 12.0, f"visibility_10_{m:g}")
            for m in (0.1, 0.2, 0.3, 0.5)]
    rows += [SweepRow(f"every:{n}", "every", {"interval": n}, 90 - n / 10, 95 - n / 20, 600 // n, 500, 12.0,
                      f"every_{n}") for n in (30, 90, 120)]
    return rows


def test_plot_sweep_writes_a_png(tmp_path):
    out = plot_sweep(_sweep_rows(), tmp_path / "sub" / "sweep.png", title="tiny sweep")
    assert out == tmp_path / "sub" / "sweep.png"
    _png_ok(out)
    assert not list((tmp_path / "sub").glob("*.tmp*"))


def test_plot_sweep_edge_cases(tmp_path):
    rows = _sweep_rows()
    _png_ok(plot_sweep([r for r in rows if r.kind == "every"], tmp_path / "refs.png"))
    _png_ok(plot_sweep([r for r in rows if r.kind != "every"], tmp_path / "grid.png", metric="adi"))
    nan_row = SweepRow("visibility:10,0.9", "visibility", {"vis_tau": 10.0, "vis_min": 0.9}, math.nan,
                       math.nan, 3, 0, math.nan)
    _png_ok(plot_sweep(rows + [nan_row], tmp_path / "nan.png"))
    _png_ok(plot_sweep([], tmp_path / "empty.png"))
    with pytest.raises(ValueError, match="use add or adi"):
        plot_sweep(rows, tmp_path / "x.png", metric="auc")


def _row(scene, oid, i, add, vis, reinit="", event=""):
    pose = np.eye(4)
    return RecordRow(scene, i + 1, i, oid, bool(reinit), reinit, event, vis, 200, add, add * 0.5,
                     1.0, 1.0, 1.0, 3.0, pose, pose)


def _run_rows():
    rows = []
    for scene, oid in ((48, 1), (48, 6), (49, 1)):
        for i in range(40):
            reinit = "init" if i == 0 else ("every:30" if i == 30 else
                                            ("visibility 0.12<0.3" if i == 17 and oid == 6 else ""))
            event = "empty_segment" if 20 <= i < 24 else ""
            add = [3.0 + i, math.inf if i == 22 else 3.0 + i, math.nan if i > 35 else 2.0 + i % 7][oid % 3]
            rows.append(_row(scene, oid, i, add, max(0.0, 0.9 - 0.02 * i), reinit, event))
    return rows[::-1]  # order must not matter


def test_plot_run_one_file_per_scene_object(tmp_path):
    paths = plot_run(_run_rows(), tmp_path / "plots", vis_threshold=0.3)
    assert [p.name for p in paths] == ["obj01_scene48.png", "obj06_scene48.png", "obj01_scene49.png"]
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(p.name for p in paths)
    for p in paths:
        _png_ok(p)
    assert run_plot_name(20, 59) == "obj20_scene59.png"


def test_plot_run_without_threshold_or_gt(tmp_path):
    rows = [_row(50, 3, i, math.nan, math.nan if i == 2 else 0.5) for i in range(5)]
    (p,) = plot_run(rows, tmp_path)
    _png_ok(p)
    assert plot_run([], tmp_path / "none") == []


def test_plot_run_step_panel_hook(tmp_path):
    """Rows that carry a ``step_size`` (the agent's, later) get a third panel."""
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class StepRow(RecordRow):
        step_size: float | None = None

    base = [_row(48, 1, i, 5.0, 0.8) for i in range(10)]
    rows = [StepRow(**{**r.__dict__, "step_size": 0.001 * (i + 1)}) for i, r in enumerate(base)]
    (p3,) = plot_run(rows, tmp_path / "step", vis_threshold=0.3, step_threshold=0.005)
    (p2,) = plot_run(base, tmp_path / "nostep", vis_threshold=0.3)
    h3, h2 = _png_ok(p3)[1], _png_ok(p2)[1]
    assert h3 > h2


def test_learning_plot_draws_runs_against_steps_and_time(tmp_path):
    from trackagent.viewers.plots import LEARNING_PANELS, learning_figure, plot_learning

    rows = [{"epoch": e, "steps": 160_000 * e, "seconds": 500.0 * e, "probe_rot_sign_acc": 0.5 + 0.1 * e,
             "probe_trans_sign_acc": 0.9, "probe_after_add_mm": 5.0 / e, "probe_exact_after_add_mm": 3.0 / e}
            for e in (1, 2, 3)]
    no_probe = [{"epoch": 1, "steps": 1000, "seconds": 10.0}]  # runs without the benchmark are skipped
    runs = {"a": rows, "b": rows[:1], "c": no_probe}
    _png_ok(plot_learning(runs, tmp_path / "l.png"))
    fig = learning_figure(runs)
    axes = np.array(fig.axes).reshape(2, len(LEARNING_PANELS))
    for col, (title, key) in enumerate(LEARNING_PANELS):
        top, bottom = axes[:, col]
        assert top.get_title() == title
        assert top.get_xlabel() == "agent steps seen (M)" and bottom.get_xlabel() == "training wall time (min)"
        for ax, xs in ((top, [0.16, 0.32, 0.48]), (bottom, [500 / 60, 1000 / 60, 1500 / 60])):
            lines = [ln for ln in ax.get_lines() if ln.get_linestyle() != "--"]  # the runs, not the targets
            assert len(lines) == 2  # run c has no probe figures
            a, b = lines
            assert np.allclose(a.get_xdata(), xs) and np.allclose(a.get_ydata(), [r[key] for r in rows])
            assert np.allclose(b.get_xdata(), xs[:1]) and np.allclose(b.get_ydata(), [rows[0][key]])
        assert top.get_yscale() == ("linear" if "sign" in key else "log")
    assert [t.get_text() for t in axes[0, 0].get_legend().get_texts()] == ["a", "b"]
