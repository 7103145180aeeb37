"""cgvu.app.inputs: the steering note in words."""

from cgvu.app import inputs
from cgvu.pipeline import ForceState


def _effect(inside):
    return {"share": 1.0, "changed_from_s": 1.0, "mean_cm": 2.0, "max_cm": 5.0, "inside_cm": inside}


def test_the_steering_note_weighs_the_change_against_two_natural_takes_apart():
    force = ForceState(1, 3, 1.0, 2.0)
    small = inputs.steer_note(force, 0, _effect(1.2), takes_apart_cm=4.3)
    big = inputs.steer_note(force, 0, _effect(5.0), takes_apart_cm=4.3)
    assert "upper body is 1.2 cm from the unforced sample" in small and "a smaller change than another performance" in small
    assert "(two natural takes of one gesture are 4.3 cm apart: another performance)" in big
    unknown = inputs.steer_note(force, 0, _effect(1.2))  # a model file without the reference
    assert "1.2 cm from the unforced sample." in unknown and "natural takes" not in unknown
    same = inputs.steer_note(force, 0, {**_effect(None), "changed_from_s": None})
    assert same.endswith("(the forced state was already selected).")
