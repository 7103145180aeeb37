"""Time the sampling rollout (``Generator.sample``, cgvu.sampling) for several block sizes.

    .venv/bin/python scripts/bench_rollout.py [--checkpoint FILE] [--seconds 56] [--samples 4]
        [--rounds 7] [--blocks 1 2 3 4 5 10] [--chunks 64 128 256 512 1024 4096]

The generator on one thread, as the pipeline runs it, on seeded random speech features of the given
length (the rollout's cost does not depend on the values) and the model's start pose. A model that
reads its past poses is timed for each past-pose block size (``cgvu.sampling.PAST_BLOCK``); one that
does not (``train.past_dropout`` = 1, the shipped default) for each chunk of frames computed at once
(``cgvu.sampling.FRAME_CHUNK``) and, as "loop", frame by frame as a past reader is. The variants run in
alternating rounds, so a busy machine slows them alike; prints each one's median and fastest time
and its ratio to real time, and which one the library uses.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

import cgvu.sampling as sampling_module
from cgvu.layers import gumbel_noise
from cgvu.model import Draws, Speech, effective_noise_blend, selection_args
from cgvu.pipeline import load_model
from cgvu.threads import one_torch_thread
from cgvu.timeline import FPS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seconds", type=float, default=56.0)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--blocks", type=int, nargs="+", default=[1, 2, 3, 4, 5, 10])
    ap.add_argument("--chunks", type=int, nargs="+", default=[64, 128, 256, 512, 1024, 4096])
    args = ap.parse_args()
    m = load_model(args.checkpoint)
    cfg, G = m.config.model, m.generator
    n, S = int(round(args.seconds * FPS)), args.samples
    g = torch.Generator().manual_seed(0)
    need = n + cfg.future_frames - 1
    audio = torch.randn((1, need, cfg.audio_dim), generator=g).expand(S, -1, -1)
    words = torch.randn((1, need, cfg.word_width), generator=g).expand(S, -1, -1)
    start = torch.as_tensor(m.norm.pose(m.start_pose), dtype=torch.float32)
    past = start[None, None].expand(S, cfg.past_frames, -1).contiguous()
    gumbel = gumbel_noise((S, n, cfg.n_modules, cfg.n_states), g)
    temperature, scale = selection_args(cfg, m.config.sampling_temperature, m.config.train.temp_end)
    draws = Draws(temperature, gumbel=gumbel, score_scale=scale, blend=effective_noise_blend(cfg), spread=cfg.state_spread)
    reads_past = bool(G.fc_in.weight[:, G.speech_inputs :].any())
    committed = {
        "PAST_BLOCK": sampling_module.PAST_BLOCK,
        "FRAME_CHUNK": sampling_module.FRAME_CHUNK,
        "_SKIP_UNREAD_PAST": sampling_module._SKIP_UNREAD_PAST,
    }
    if reads_past:
        variants = {f"block {b}": {"PAST_BLOCK": b} for b in args.blocks}
        library = f"block {committed['PAST_BLOCK']}"
    else:
        variants = {f"chunk {c}": {"FRAME_CHUNK": c} for c in args.chunks}
        variants["loop"] = {"_SKIP_UNREAD_PAST": False}  # the frame loop, adding the zero past products
        library = f"chunk {committed['FRAME_CHUNK']}"
    times: dict[str, list[float]] = {v: [] for v in variants}
    try:
        with torch.inference_mode(), one_torch_thread():
            for r in range(args.rounds + 1):  # the first round warms up and is not counted
                for name, settings in variants.items():
                    for key, value in settings.items():
                        setattr(sampling_module, key, value)
                    t = time.perf_counter()
                    G.sample(Speech(audio, words), past, n, draws)
                    if r:
                        times[name].append(time.perf_counter() - t)
                    for key, value in committed.items():
                        setattr(sampling_module, key, value)
    finally:
        for key, value in committed.items():
            setattr(sampling_module, key, value)
    for name, v in times.items():
        row = {
            "variant": name,
            "median_s": round(statistics.median(v), 4),
            "min_s": round(min(v), 4),
            "median_rtf": round(args.seconds / statistics.median(v), 1),
            "library": name == library,
        }
        print(json.dumps(row))


if __name__ == "__main__":
    main()
