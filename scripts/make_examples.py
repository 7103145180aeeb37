"""Write the app's example speech: assets/examples/<name>.wav (16 kHz mono PCM16) and <name>.txt.

Synthesised offline with espeak-ng (``cgvu.speech.tts``), so the repository ships no third-party audio.
Deterministic: the same espeak-ng gives the same files. Usage: .venv/bin/python scripts/make_examples.py
"""

from __future__ import annotations

from cgvu import paths
from cgvu.speech import audio, tts

EXAMPLES = [  # (file name, voice, text): sentences with something to gesture about
    (
        "big_fish",
        tts.Voice("en-us+m3", rate_wpm=150, pitch=45),
        "Let me show you how big the fish was. It was this big, and it was really heavy.",
    ),
    (
        "turn_around",
        tts.Voice("en-gb+f2", rate_wpm=145, pitch=65),
        "First we go to the left, then we turn around and walk all the way back.",
    ),
    (
        "stop_here",
        tts.Voice("en-us+f3", rate_wpm=160, pitch=60),
        "No, no, I said that we should stop right here and think again.",
    ),
]


def main() -> None:
    out = paths.ASSETS / "examples"
    out.mkdir(parents=True, exist_ok=True)
    for name, voice, text in EXAMPLES:
        y = tts.synthesize(text, voice)
        audio.write_wav(out / f"{name}.wav", y)
        (out / f"{name}.txt").write_text(text + "\n", encoding="utf-8")
        print(f"{out / name}.wav: {len(y) / audio.SAMPLE_RATE:.1f} s, {voice.name}")


if __name__ == "__main__":
    main()
