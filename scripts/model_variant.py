"""A copy of a model file with inference-time fields of its configuration changed (the model card's
switch measurements: the same weights with one switch set back).

Usage: .venv/bin/python scripts/model_variant.py SRC.pt DST.pt model.noise_hold=1 [model.KEY=VALUE ...]

Only sampling-time fields may change (how the states are drawn, the smoothing); the others (window
lengths, widths) would not fit the weights, and are refused.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from cgvu import checkpoint
from cgvu.config import SAMPLING_ONLY_FIELDS

# sampling-time fields: those training never reads, and the state draw's own (held noise, temperature
# mode), which the weights fit whatever their values
INFERENCE_FIELDS = {f"model.{f}" for f in SAMPLING_ONLY_FIELDS} | {"model.noise_hold", "model.temperature_mode"}


def variant(src: Path, dst: Path, overrides: list[str]) -> None:
    bad = [o for o in overrides if o.split("=", 1)[0] not in INFERENCE_FIELDS]
    if bad:
        raise SystemExit(f"only inference-time fields can change ({', '.join(sorted(INFERENCE_FIELDS))}); got {bad}")
    payload = torch.load(src, weights_only=True)
    cfg = checkpoint.config_of(payload).with_overrides(overrides)  # every field, older files migrated
    payload["config"] = json.dumps(cfg.to_dict(), sort_keys=True)
    checkpoint.save(payload, dst)


if __name__ == "__main__":
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    variant(Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3:])
