"""The shipped models: each file's configuration is the named configuration it claims to be."""

import pytest

from cgvu import checkpoint, paths
from cgvu.config import preset


@pytest.mark.parametrize("name", ["default", "paper"])
def test_a_shipped_model_is_its_configuration(name):
    m = checkpoint.load(paths.ASSETS / f"{name}_model.pt")
    want = preset(name).with_overrides([f"model.pose_dim={m.config.model.pose_dim}"])
    assert m.config == want, "re-ship the models (scripts/ship_models.py) after changing the configuration"
