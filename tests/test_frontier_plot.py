"""scripts/frontier_plot.py: samples apart against semantic accuracy, from evaluate's report.json."""

import json

import numpy as np
import pytest

from tests.scripts import load_script

F = load_script("frontier_plot")


def _report(*models):
    """N, a static condition and model conditions (name, ratio, top-1, top-5)."""
    conds = [
        {"name": "N", "metrics": {"semantic_top1": 0.62, "semantic_top5": 0.89, "sample_take_ratio": None}},
        {"name": "static", "metrics": {"semantic_top1": 0.0, "semantic_top5": 0.0, "sample_take_ratio": 0.0}},
    ]
    for name, r, t1, t5 in models:
        conds.append(
            {"name": name, "metrics": {"sample_take_ratio": r, "semantic_top1": t1, "semantic_top5": t5, "fgd_w30": 9.0}}
        )
    return {"conditions": conds}


def _write(folder, report):
    folder.mkdir()
    (folder / "report.json").write_text(json.dumps(report))
    return str(folder)


def test_the_points_the_bars_and_the_figure(tmp_path, capsys):
    a = _write(tmp_path / "ev_a", _report(("model", 0.3, 0.45, 0.70), ("model T=2", 0.65, 0.41, 0.66)))
    b = _write(tmp_path / "ev_b", _report(("model", 0.7, 0.39, 0.70)))
    out = tmp_path / "fig" / "frontier.png"
    F.main([str(out), f"loss={a}", f"other={b}", "--bars", "0.6", "0.40", "0.65"])
    text = capsys.readouterr().out
    rows = [ln for ln in text.splitlines() if ln.startswith("| loss") or ln.startswith("| other")]
    assert len(rows) == 3  # static and N are not model points
    assert "| loss | ev_a | model T=2 | 0.650 | 0.410 | 0.660 | 9.00 |" in rows
    # only the point inside all three bars is listed: ev_b misses top-1, ev_a's model the ratio
    assert "1 of 3 points meet" in text and "loss ev_a model T=2: 0.650 / 0.410 / 0.660" in text
    from matplotlib.image import imread

    img = imread(out)
    assert img.shape[0] > 300 and img.shape[1] > 600 and np.std(img[..., :3]) > 0.05  # a drawn figure, not blank


def test_within_and_the_natural_point():
    pts = [
        {"ratio": 0.6, "top1": 0.40, "top5": 0.65},
        {"ratio": 0.59, "top1": 0.9, "top5": 0.9},
        {"ratio": 1.0, "top1": 0.5, "top5": 0.64},
    ]
    assert F.within(pts, (0.6, 0.40, 0.65)) == pts[:1]  # the bars are inclusive
    assert F.natural_point(_report()) == {"ratio": 1.0, "top1": 0.62, "top5": 0.89}


def test_reports_it_cannot_read_are_refused(tmp_path):
    one = _write(tmp_path / "ev_one", _report(("model", None, 0.4, 0.6)))
    with pytest.raises(SystemExit, match="--samples 2 or more"):
        F.main([str(tmp_path / "f.png"), f"x={one}"])
    with pytest.raises(SystemExit, match="does not exist"):
        F.main([str(tmp_path / "f.png"), f"x={tmp_path / 'missing'}"])
    with pytest.raises(SystemExit, match="LABEL=EV"):
        F.main([str(tmp_path / "f.png"), "no-folders"])
    other = _report(("model", 0.3, 0.4, 0.6)) | {"corpus": "/c", "split": "test"}
    val = _write(tmp_path / "ev_val", _report(("model", 0.3, 0.4, 0.6)) | {"corpus": "/c", "split": "val"})
    with pytest.raises(SystemExit, match="one corpus and split"):
        F.main([str(tmp_path / "f.png"), f"x={val}", f"y={_write(tmp_path / 'ev_test', other)}"])
    none = _write(tmp_path / "ev_none", _report())
    with pytest.raises(SystemExit, match="no model condition"):
        F.main([str(tmp_path / "f.png"), f"x={none}"])
