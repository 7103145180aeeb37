"""scripts/model_variant.py: the model card's sampling-time switch measurements use the same weights
with one configuration field changed."""

import numpy as np
import pytest
import torch

from cgvu.pipeline import GenerationRequest, Pipeline
from cgvu.speech import audio
from tests.random_model import random_checkpoint, sine_speech
from tests.scripts import load_script


def _script():
    return load_script("model_variant")


def test_a_variant_keeps_the_weights_and_changes_only_the_field(tmp_path):
    src = random_checkpoint(tmp_path / "model.pt", noise_hold=10)
    dst = tmp_path / "hold1.pt"
    _script().variant(src, dst, ["model.noise_hold=1"])
    a, b = Pipeline(src), Pipeline(dst)
    assert (a.model.config.model.noise_hold, b.model.config.model.noise_hold) == (10, 1)
    wa, wb = torch.load(src, weights_only=True)["generator"], torch.load(dst, weights_only=True)["generator"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    req = GenerationRequest(audio=sine_speech(3.0), sample_rate=audio.SAMPLE_RATE, transcript=[], samples=2, seed=1)
    assert not np.array_equal(a.generate(req).samples[0].pose, b.generate(req).samples[0].pose)


def test_a_field_the_weights_depend_on_is_refused(tmp_path):
    src = random_checkpoint(tmp_path / "model.pt")
    with pytest.raises(SystemExit, match="only inference-time fields"):
        _script().variant(src, tmp_path / "bad.pt", ["model.hidden=8"])
    assert not (tmp_path / "bad.pt").exists()
