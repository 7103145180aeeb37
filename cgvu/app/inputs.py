"""Checking what a user sends (speech, words, seed, samples, rig) and building the GenerationRequest;
the tables and note the app shows for a result."""

from __future__ import annotations

import unicodedata
from pathlib import Path

from cgvu.app.registry import model_path
from cgvu.app.settings import AppError, AppSettings
from cgvu.config import MAX_OUTPUT_FPS, MAX_SAMPLES, MAX_SEED
from cgvu.speech.words import tokenize

# ----------------------------------------------------------------------------------------------
# Checking a generation request
# ----------------------------------------------------------------------------------------------
# A small stop-word check, not a language identifier: English text nearly always holds some of its
# most frequent words, and text in a common European language nearly always holds several of its
# own (words spelled the same in English are left out of those lists). Text in a non-Latin script
# is refused by script alone. Other Latin-script languages pass and are aligned or estimated.
_ENGLISH = frozenset(
    """a about after all also an and any are as at back be because been but by can
could day do does don't even first for from get give go good had has have he her here him his how i
i'm if in into is it it's its just know like look make me more my new no not now of on one only or
other our out over said say see she so some take than that the their them then there these they
think this time to two up us use very want was way we well were what when which who will with
would year you your""".split()
)
_FOREIGN = {
    "French": "le la les des du une est et je tu il nous vous ils elle sont avec pour pas mais sur dans "
    "qui que très bien suis être avoir fait cette ces mon ma mes votre aujourd'hui bonjour merci oui",
    "German": "der die das und ist ich du er sie wir ihr nicht ein eine einer mit für auf dem den des "
    "von zu ist sind habe haben heute keine kein mein dein dich mich auch noch nur schon wie",
    "Spanish": "el los las del y es un una con por para pero muy como está estoy soy tengo hola gracias "
    "sí yo él ella nosotros que qué en la casa",
    "Italian": "il lo gli della di che è sono ho hai con per non una questo questa mio mia ciao grazie molto anche come sempre",
    "Portuguese": "o os as da do das dos e é um uma com não para muito eu ele ela você obrigado sim está estou são",
    "Dutch": "de het een en niet ik je jij hij zij wij met voor op van dat dit ook maar vandaag "
    "goed heel mooi weer heb hebben zijn geen naar waar wat",
}
_FOREIGN_WORDS = {lang: frozenset(w for w in ws.split() if w not in _ENGLISH) for lang, ws in _FOREIGN.items()}


def check_english(text: str) -> None:
    """AppError when ``text`` is clearly not English (the aligner and the word model are English)."""
    letters = [c for c in text if c.isalpha()]
    if not letters:
        return
    latin = sum(unicodedata.name(c, "").startswith("LATIN") for c in letters)
    if latin < 0.8 * len(letters):
        scripts = sorted(
            {unicodedata.name(c, "?").split(" ")[0].title() for c in letters if not unicodedata.name(c, "").startswith("LATIN")}
        )
        raise AppError(
            f"the text is not in English (it is written in {', '.join(scripts[:3])} script); "
            "the aligner and the word model know English only: give the English words spoken, "
            "or leave the text empty"
        )
    toks = [t.lower().replace("’", "'") for t in tokenize(text)]
    english = sum(t in _ENGLISH for t in toks)
    lang, hits = max(((lang, sum(t in ws for t in toks)) for lang, ws in _FOREIGN_WORDS.items()), key=lambda x: x[1])
    if hits >= 2 and hits > english:
        raise AppError(
            f"the text looks like {lang}, not English; the aligner and the word model know English "
            "only: give the English words spoken, or leave the text empty"
        )


def speech_duration_s(path: Path) -> float | None:
    """Duration from the file header when libsndfile reads it (cheap), else None."""
    import soundfile as sf

    try:
        return float(sf.info(str(path)).duration)
    except (RuntimeError, sf.SoundFileError):
        return None


def check_speech_file(path, max_s: float) -> Path:
    """The uploaded speech file as a Path; raises AppError when none came, it is empty, or it lasts over ``max_s`` seconds."""
    if path is None or str(path).strip() == "":
        raise AppError("no speech given: upload a speech file or record one with the microphone")
    p = Path(path)
    if not p.is_file():
        raise AppError("the speech file did not arrive; upload it again")
    if p.stat().st_size == 0:
        raise AppError("the speech file is empty")
    dur = speech_duration_s(p)
    if dur is not None and dur > max_s:
        raise AppError(f"the speech lasts {dur:.0f} s; this app takes at most {max_s:.0f} s (cut it shorter)")
    return p


def parse_seed(seed) -> int:
    """The seed box's value as an int; raises AppError unless it is a whole number from 0 to MAX_SEED."""
    try:
        v = float(seed)
    except (TypeError, ValueError):
        raise AppError(f"the seed must be a whole number, got {seed!r}") from None
    if not v.is_integer() or not 0 <= v <= MAX_SEED:
        raise AppError(f"the seed must be a whole number from 0 to {MAX_SEED}, got {seed!r}")
    return int(v)


def parse_samples(samples) -> int:
    """The samples box's value as an int; raises AppError unless it is a whole number from 1 to MAX_SAMPLES."""
    try:
        v = float(samples)
    except (TypeError, ValueError):
        raise AppError(f"the number of samples must be 1-{MAX_SAMPLES}, got {samples!r}") from None
    if not v.is_integer() or not 1 <= v <= MAX_SAMPLES:
        raise AppError(f"the number of samples must be 1-{MAX_SAMPLES}, got {samples!r}")
    return int(v)


def temperature_info(mc, trained: float) -> str:
    """What the temperature slider does for a model (its ``temperature_mode``; cgvu.model.selection_args)."""
    if not mc.use_states:
        return "this model has no states: the temperature changes nothing"
    if mc.temperature_mode == "categorical":
        return (
            f"how varied the samples are: higher draws the states more uniformly; {trained:g} samples as "
            "the model was trained (the paper's sampling)"
        )
    return f"Gumbel-softmax temperature of the state selection (lower: sharper); trained down to {trained:g}"


def make_request(
    settings: AppSettings,
    audio,
    text,
    transcript,
    model_label,
    seed,
    samples,
    temperature,
    force=(),
    bvh_fps=20,
    target_skeleton=None,
    joint_map=None,
):
    """Check every input and build the GenerationRequest (AppError for anything wrong)."""
    from cgvu.pipeline import GenerationRequest

    wav = check_speech_file(audio, settings.max_speech_s)
    text = (text or "").strip() or None
    transcript = Path(transcript) if transcript else None
    if text and transcript:
        raise AppError("give either the words as text or a transcript file, not both (clear one of them)")
    if text:
        check_english(text)
    if transcript is not None and transcript.suffix.lower() not in (".json", ".textgrid"):
        raise AppError(
            f"the transcript must be a GENEA JSON (.json) or a Praat TextGrid (.TextGrid) file, got {transcript.name!r}"
        )
    try:
        temp = None if temperature is None else float(temperature)
    except (TypeError, ValueError):
        raise AppError(f"the temperature must be a number, got {temperature!r}") from None
    try:
        fps = float(bvh_fps if bvh_fps not in (None, "") else 20)
    except (TypeError, ValueError):
        raise AppError(f"the BVH frame rate must be a number of frames per second, got {bvh_fps!r}") from None
    if not 1 <= fps <= MAX_OUTPUT_FPS:
        raise AppError(f"the BVH frame rate must be 1-{MAX_OUTPUT_FPS} fps, got {fps:g}")
    rig = Path(target_skeleton) if target_skeleton else None
    if rig is not None and rig.suffix.lower() != ".bvh":
        raise AppError(f"the rig must be a BVH file (.bvh), got {rig.name!r}")
    jmap = Path(joint_map) if joint_map else None
    if jmap is not None and rig is None:
        raise AppError("a joint map goes with a rig: upload the rig's BVH file too")
    if jmap is not None and jmap.suffix.lower() != ".json":
        raise AppError(f"the joint map must be a JSON file (.json), got {jmap.name!r}")
    return GenerationRequest(
        audio=wav,
        text=text,
        transcript=transcript,
        checkpoint=model_path(settings, model_label),
        samples=parse_samples(samples),
        seed=parse_seed(seed),
        temperature=temp,
        force=list(force),
        fps=fps,
        target_skeleton=rig,
        joint_map=jmap,
        max_duration_s=settings.max_speech_s,  # also for speech whose header tells no duration (m4a)
    )


def words_rows(result) -> list[list]:
    """A result's words as table rows [word, start s, end s], times rounded to ms."""
    return [[w.word, round(w.start_s, 3), round(w.end_s, 3)] for w in result.words]


def timing_rows(timings: dict) -> list[list]:
    """Stage timings (seconds by stage key) as table rows [readable stage name, seconds]."""
    names = {
        "load": "load model",
        "alignment": "word timings",
        "features": "speech features",
        "generation": "sampling",
        "export": "BVH export",
        "glb": "GLB export (3D viewers)",
        "render": "rendering",
        "first_result": "click to first result",
        "first_video": "click to first video",
        "total": "total",
    }
    return [[names.get(k, k), round(float(v), 3)] for k, v in timings.items()]


def parse_force(module, state, start_s, end_s):
    """The Steer panel's module and state (counted from 1) and range -> a ForceState."""
    from cgvu.pipeline import ForceState

    if not module or not state:
        raise AppError("pick the module and the state to force (the model needs states)")
    try:
        mod, st = int(module), int(state)
    except (TypeError, ValueError):
        raise AppError(f"module and state are whole numbers counted from 1, got {module!r}, {state!r}") from None
    if mod < 1 or st < 1:
        raise AppError(f"module and state are counted from 1, got {mod}, {st}")
    try:
        return ForceState(mod - 1, st - 1, float(start_s), float(end_s))
    except (TypeError, ValueError):
        raise AppError("the forced range needs a start and an end time in seconds") from None


def result_note(result) -> str:
    """The line the app shows above a result: where the words came from, length, seed, rate, rig, audio."""
    note = (
        f"**Words: {result.words_source}** ({result.words_note}); {result.duration_s:.2f} s of speech, "
        f"{result.n_frames} frames, seed {result.seed}, temperature {result.temperature:g}; "
        f"BVH at {result.bvh_fps:g} fps."
    )
    if result.retarget:
        note += (
            f" **Rig:** written on {result.retarget['target_skeleton']} ({result.retarget['joints']} joints, "
            f"{result.retarget['convention']} names, {len(result.retarget['parts'])} body parts mapped)."
        )
    if result.audio and result.audio.notes:
        note += " **Audio:** " + "; ".join(result.audio.notes) + "."
    return note


def steer_note(force, seed: int, effect: dict, takes_apart_cm: float | None = None) -> str:
    """What forcing did (cgvu.eval.diagnostics.steering_effect), in words; against two natural takes
    of one gesture apart (``takes_apart_cm``, the model's training corpus) when known."""
    module, state = force.module + 1, force.state + 1
    note = (
        f"Forced module {module} to state {state} from {force.start_s:g} to {force.end_s:g} s (seed {seed}). "
        f"State {state} holds {effect['share']:.0%} of module {module}'s selection there. "
    )
    if effect["changed_from_s"] is None:
        return note + "The motion did not change (the forced state was already selected)."
    note += (
        f"The motion differs from {effect['changed_from_s']:.2f} s on: mean joint distance "
        f"{effect['mean_cm']:.1f} cm, at most {effect['max_cm']:.1f} cm."
    )
    inside = effect.get("inside_cm")
    if inside is not None:
        note += f" Inside the forced range the upper body is {inside:.1f} cm from the unforced sample"
        if takes_apart_cm:
            verdict = "another performance" if inside >= takes_apart_cm else "a smaller change than another performance"
            note += f" (two natural takes of one gesture are {takes_apart_cm:.1f} cm apart: {verdict})"
        note += "."
    return note
