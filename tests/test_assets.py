"""The shipped models: each file's configuration is the named configuration it claims to be."""

import pytest

from cgvu import checkpoint, paths
from cgvu.config import preset
from tests.scripts import load_script


@pytest.mark.parametrize("name", ["default", "paper"])
def test_a_shipped_model_is_its_configuration(name):
    m = checkpoint.load(paths.ASSETS / f"{name}_model.pt")
    want = preset(name).with_overrides([f"model.pose_dim={m.config.model.pose_dim}"])
    assert m.config == want, "re-ship the models (scripts/ship_models.py) after changing the configuration"


def test_a_reship_without_the_switch_runs_keeps_the_old_table_marked(tmp_path):
    ship = load_script("ship_models")
    card = tmp_path / "MODEL_CARD.md"
    table = "| condition | FGD 30 |\n|---|---|\n| model | 12.2 |"
    card.write_text(f"# card\n\n### Validation split\n\nx\n\n{ship.SWITCH_HEADING}\nWhat it is.\n\n{table}\n\n### Next\n\ny\n")
    kept = ship._kept_switch_table(card)
    assert kept.startswith(f"\n{ship.SWITCH_HEADING}\n{ship.KEPT_NOTE}\n") and table in kept
    assert "### Next" not in kept and "Validation split" not in kept
    card.write_text(f"# card\n{kept}\n## After\n")  # shipped again: marked once, not twice
    again = ship._kept_switch_table(card)
    assert again.count(ship.KEPT_NOTE) == 1 and table in again and "After" not in again
    card.write_text("# card without a switch table\n")
    assert ship._kept_switch_table(card) == "" and ship._kept_switch_table(tmp_path / "none.md") == ""


def test_the_ablation_curves_come_from_the_runs_else_from_the_shipped_ones(tmp_path, monkeypatch):
    ship = load_script("ship_models")
    monkeypatch.setattr(ship.paths, "ASSETS", tmp_path / "assets")
    (tmp_path / "assets" / "ablations").mkdir(parents=True)
    names = list(ship.FIG4)
    with pytest.raises(SystemExit, match=names[0]):  # neither a run nor a shipped curve
        ship.ablation_curves(tmp_path / "work")
    for n in names:
        (tmp_path / "assets" / "ablations" / f"{n}.csv").write_text("epoch,val_mse\n1,0.9\n2,0.8\n")
    run = tmp_path / "work" / "runs" / "ablations" / names[0]
    run.mkdir(parents=True)
    (run / "losses.csv").write_text("epoch,val_mse\n1,0.9\n2,0.8\n3,0.7\n")
    curves = ship.ablation_curves(tmp_path / "work")
    assert curves[names[0]] == run / "losses.csv"
    assert all(curves[n] == tmp_path / "assets" / "ablations" / f"{n}.csv" for n in names[1:])
    assert ship._epochs(tmp_path / "work") == "2/3"
