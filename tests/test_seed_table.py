"""scripts/seed_table.py: recipes over training seeds, from evaluate's report.json."""

import json

import pytest

from tests.scripts import load_script

T = load_script("seed_table")


def _report(ratio, fgd, acc):
    keys = [k for k, _, _ in T.COLUMNS if k != "acceleration_ratio"]
    model = {k: 1.0 for k in keys} | {"sample_take_ratio": ratio, "fgd_w30": fgd, "acceleration": acc}
    return {"conditions": [{"name": "N", "metrics": {"acceleration": 2.0}}, {"name": "model", "metrics": model}]}


def test_the_seed_table_gives_means_sds_differences_and_the_resolution(tmp_path, capsys):
    runs = {
        "base": [(0.2, 10.0, 2.0), (0.3, 11.0, 2.2), (0.4, 12.0, 2.4)],
        "cand": [(0.5, 10.0, 2.0), (0.6, 11.5, 2.0), (0.7, 12.0, 2.0)],
    }
    args = []
    for name, rows in runs.items():
        folders = []
        for i, r in enumerate(rows):
            (tmp_path / f"{name}{i}").mkdir()
            (tmp_path / f"{name}{i}" / "report.json").write_text(json.dumps(_report(*r)))
            folders.append(str(tmp_path / f"{name}{i}"))
        args.append(f"{name}=" + ",".join(folders))
    T.main(args + ["--against", "base", "--paired"])
    out = capsys.readouterr().out.splitlines()
    col = [h for _, h, _ in T.COLUMNS]
    ratio, fgd, acc = 1 + col.index("apart / takes"), 1 + col.index("FGD 30"), 1 + col.index("accel. / N")
    cells = {ln.split("|")[1].strip(): [c.strip() for c in ln.split("|")[1:-1]] for ln in out[2:]}
    assert cells["base base1"][acc] == "1.10"  # against N's acceleration
    assert cells["**base**, mean ± sd of 3"][ratio] == "0.300 ± 0.100"
    assert cells["cand - base"][ratio] == "+0.3"
    assert cells["resolved difference (2 sd sqrt(2/3))"][ratio] == f"{2 * 0.1 * (2 / 3) ** 0.5:.3g}"
    assert cells["cand - base, paired"][ratio].startswith("+0.3 ± ") and "(res. " in cells["cand - base, paired"][ratio]
    assert cells["cand - base, paired"][fgd].startswith("+0.167")
    # one seed: its row, no "± 0" (a seed's sd is not known from itself); the difference still shown
    T.main([args[0], "one=" + args[1].split("=")[1].split(",")[0], "--against", "base"])
    out = capsys.readouterr().out.splitlines()
    cells = {ln.split("|")[1].strip(): [c.strip() for c in ln.split("|")[1:-1]] for ln in out[2:]}
    assert "**one**, mean ± sd of 1" not in cells and cells["one - base"][ratio] == "+0.2"
    with pytest.raises(SystemExit, match="no condition"):
        T.model_metrics({"conditions": [{"name": "N", "metrics": {}}]})
    with pytest.raises(SystemExit, match="as many seeds"):
        T.main([args[0], args[1].split(",")[0], "--against", "base", "--paired"])
