"""The cgvu Gradio app: speech (+ words) -> sampled 3D gestures, state steering, training, model cards.

    python app.py          # http://127.0.0.1:7860, on the shipped default model

Widgets and wiring only: every handler checks its inputs with cgvu.app (settings from CGVU_*
environment variables in cgvu.app.settings and the README's "The app" section), runs cgvu.pipeline
or a training job (cgvu.app.jobs), and writes files with cgvu.outputs, the same calls the CLI makes.
``demo`` is built at import; it launches only under ``__main__``.

Endpoints (gradio_client): /generate, /steer, /new_seed, /start_training, /stop_training; see
the README for their arguments.
"""

from __future__ import annotations

import contextlib
import logging
import os
import random
import time
from types import SimpleNamespace

os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"  # before gradio is imported: no telemetry

import gradio as gr  # noqa: E402

from cgvu import paths  # noqa: E402
from cgvu.app import cards, inputs, jobs, registry, safety, workdir  # noqa: E402
from cgvu.app.settings import AppSettings, import_request_modules, limit_malloc_arenas, warm_up  # noqa: E402
from cgvu.config import MAX_SAMPLES, MAX_SEED, PRESETS  # noqa: E402
from cgvu.errors import UserError  # noqa: E402
from cgvu.eval.diagnostics import steering_effect  # noqa: E402
from cgvu.outputs import write as outputs  # noqa: E402
from cgvu.pipeline import Pipeline, load_model  # noqa: E402

EXAMPLES_DIR = paths.ASSETS / "examples"
SOURCES = jobs.SOURCES
CSS = ".sample-row {align-items: flex-start}"


@contextlib.contextmanager
def user_errors():
    """The user's errors (cgvu.errors.UserError: readable one-line messages) -> gr.Error; anything
    else is a bug and reaches gradio as one (a generic error on the page, its traceback in the log)."""
    try:
        yield
    except UserError as e:
        raise gr.Error(str(e), print_exception=False) from None


def _examples() -> list[list[str]]:
    out = []
    for wav in sorted(EXAMPLES_DIR.glob("*.wav")):
        txt = wav.with_suffix(".txt")
        out.append([str(wav), txt.read_text(encoding="utf-8").strip() if txt.is_file() else ""])
    return out


TEMPERATURE_SLIDER = (0.1, 3.0)  # the app's range; a model's own temperature outside it is clamped to it


class _Answer:
    """What the Generate tab shows for one request, as it fills in: the files, the 3D viewers and
    the words first (BVH and GLB written together: tens of ms), then the videos, then the heatmaps,
    the wrist picture and the zip. ``emit`` gives the outputs in the order of the page's wiring."""

    def __init__(self, result, folder, render: bool):
        self.result, self.folder, self.render = result, folder, render
        self.summary = outputs.write_outputs(result, folder, glb=True)
        self.timings = dict(self.summary["timings_s"])  # the pipeline's and the files', then this request's
        S = self.S = len(result.samples)
        self.bvhs = [str(folder / n) for n in self.summary["samples"]]
        self.glbs = [str(folder / n) for n in self.summary["glb"]]
        self.viewers = [
            gr.update(value=self.glbs[k], visible=True) if k < S else gr.update(value=None, visible="hidden")
            for k in range(MAX_SAMPLES)
        ]
        self.note = inputs.result_note(result)
        self.videos, self.heatmaps = [None] * MAX_SAMPLES, [None] * MAX_SAMPLES
        self.rows = [gr.update(visible=k < S and render) for k in range(MAX_SAMPLES)]
        self.zip = None
        self.sbs = gr.update(value=None, visible=render and S > 1)
        self.wrists = gr.update(value=None, visible=render)
        self.renders: dict = {"videos": [], "heatmaps": []} if render else {}

    def emit(self) -> tuple:
        """BVH files, zip, result.json, words, words note, stage times, side-by-side, wrists, 8
        videos, 8 heatmaps, 8 sample rows, GLB files, 8 viewers."""
        return (
            self.bvhs,
            self.zip,
            self.summary,
            inputs.words_rows(self.result),
            self.note,
            inputs.timing_rows(self.timings),
            self.sbs,
            self.wrists,
            *self.videos,
            *self.heatmaps,
            *self.rows,
            self.glbs,
            *self.viewers,
        )

    def settle_viewers(self) -> None:
        """The viewers have their files; later answers leave them be (a viewer sent its file again
        would load it again, and the figure the user is turning would jump back)."""
        self.viewers = [gr.update(visible=True if k < self.S else "hidden") for k in range(MAX_SAMPLES)]

    def render_videos(self) -> None:
        """Every sample's video and the side-by-side, from one rendering pass (about half the time
        of one by one), so they appear together: they are what the user waits for."""
        rendered = outputs.render_sample_videos(self.result, self.folder)
        for k in range(1, self.S + 1):
            self.videos[k - 1] = str(rendered[k - 1])
            self.renders["videos"].append(f"sample_{k}.mp4")
        if self.S > 1:
            self.sbs = gr.update(value=str(rendered[-1]), visible=True)
            self.renders["side_by_side"] = "side_by_side.mp4"

    def render_pictures(self) -> None:
        """The state heatmaps and the wrist picture."""
        for k, path in enumerate(outputs.render_heatmaps(self.result, self.folder), 1):
            self.heatmaps[k - 1] = str(path)
            self.renders["heatmaps"].append(path.name)
        self.wrists = gr.update(value=str(outputs.render_wrists(self.result, self.folder)), visible=True)
        self.renders["trajectories"] = "wrists.png"

    def finish(self) -> None:
        """result.json with the renders and the final times, and the zip of everything."""
        zip_path, self.summary = outputs.finish_outputs(self.folder, self.summary, self.renders, self.timings)
        self.zip = str(zip_path)


class CgvuApp:
    """The handlers. Each takes the widgets' values and returns theirs, so tests call them directly."""

    def __init__(self, settings: AppSettings):
        self.settings = settings
        self.trainer = jobs.TrainingManager()

    # -- models --------------------------------------------------------------------------------
    def model_labels(self) -> list[str]:
        return [e.label for e in registry.list_models(self.settings)]

    def model_update(self, current: str | None = None):
        labels = self.model_labels()
        value = current if current in labels else (labels[0] if labels else None)
        return gr.update(choices=labels, value=value)

    def default_temperature(self, label: str | None) -> float:
        """The sampling temperature a model uses when none is asked for, within the slider's range
        (0.5 when it cannot load): the slider starts at the first model's, so an API call that
        leaves it out samples as that model would, and moves to each model picked in the page."""
        try:
            t = load_model(registry.model_path(self.settings, label)).config.sampling_temperature
        except (ValueError, OSError):
            return 0.5
        return min(max(t, TEMPERATURE_SLIDER[0]), TEMPERATURE_SLIDER[1])

    def model_info(self, label: str | None):
        """Steering choices (modules, states) and the temperature default of the picked model."""
        try:
            m = load_model(registry.model_path(self.settings, label))
        except ValueError as e:
            return gr.update(choices=[], value=None), gr.update(choices=[], value=None), f"*{e}*", gr.skip()
        mc = m.config.model
        temp = gr.update(value=self.default_temperature(label), info=inputs.temperature_info(mc, m.config.train.temp_end))
        if not mc.use_states:
            note = "*This model was trained without states (ablation): there is no state to force.*"
            return gr.update(choices=[], value=None), gr.update(choices=[], value=None), note, temp
        mods = [str(i) for i in range(1, mc.n_modules + 1)]
        states = [str(i) for i in range(1, mc.n_states + 1)]
        return (
            gr.update(choices=mods, value=mods[0]),
            gr.update(choices=states, value=states[0]),
            f"{mc.n_modules} modules with {mc.n_states} states each.",
            temp,
        )

    def card(self, label: str | None):
        try:
            with workdir.request_dir(self.settings, "card") as folder:
                md, curve, figures = cards.model_card(self.settings, label, folder)
        except ValueError as e:
            return f"*{e}*", None, gr.update(value=[], visible=False)
        return md, (str(curve) if curve else None), gr.update(value=figures, visible=bool(figures))

    # -- generation ----------------------------------------------------------------------------
    @staticmethod
    def new_seed() -> int:
        return random.SystemRandom().randrange(MAX_SEED + 1)

    def generate(
        self,
        audio,
        text,
        transcript,
        model,
        seed,
        samples,
        temperature,
        render=True,
        bvh_fps=20,
        target_skeleton=None,
        joint_map=None,
        progress=gr.Progress(),
    ):
        """Generate; yields the BVH and GLB files, the 3D viewers and the words first, then each rendered
        video as it is done.

        Outputs: BVH files, zip, result.json, words table, words note, timings table, side-by-side
        video, wrists picture, 8 videos, 8 heatmaps, the 8 sample rows' visibility (not in the API),
        then the GLB files and the 8 3D viewers (each sample's GLB)."""
        t_click = time.perf_counter()
        with user_errors():
            req = inputs.make_request(
                self.settings,
                audio,
                text,
                transcript,
                model,
                seed,
                samples,
                temperature,
                bvh_fps=bvh_fps,
                target_skeleton=target_skeleton,
                joint_map=joint_map,
            )
            progress(0.0, desc="loading the model")
            result = Pipeline(req.checkpoint).generate(req, progress=lambda f, msg: progress(0.5 * f, desc=msg))
            root = workdir.claim_request_dir(self.settings)
        try:  # the folder is this request's until the last output is sent (workdir)
            with user_errors():
                answer = _Answer(result, root / "result", bool(render))
            if result.words_source == "estimated":
                gr.Warning(result.words_note)
            answer.timings["first_result"] = time.perf_counter() - t_click
            yield answer.emit()
            answer.settle_viewers()
            t_render = time.perf_counter()
            if render:
                S = len(result.samples)
                progress(0.6, desc=f"rendering {S} sample video(s)" + (" and the side-by-side video" if S > 1 else ""))
                answer.render_videos()
                answer.timings["first_video"] = time.perf_counter() - t_click
                yield answer.emit()
                progress(0.9, desc="drawing the state heatmaps")
                answer.render_pictures()
            answer.timings["render"] = time.perf_counter() - t_render
            answer.timings["total"] = time.perf_counter() - t_click
            answer.finish()
            yield answer.emit()
        finally:
            workdir.release_request_dir(root)

    def steer(self, audio, text, transcript, model, seed, temperature, module, state, start_s, end_s, progress=gr.Progress()):
        """Sample 1 with and without a forced state, same seed: a side-by-side video (unforced left,
        forced right), both heatmaps, the forced BVH and a note on how much the motion changed."""
        with user_errors():
            force = inputs.parse_force(module, state, start_s, end_s)
            req = inputs.make_request(self.settings, audio, text, transcript, model, seed, 1, temperature)
            pipe = Pipeline(req.checkpoint)
            progress(0.05, desc="sampling without forcing")
            plain = pipe.generate(req)
            progress(0.25, desc=f"sampling with module {module} forced to state {state}")
            req.force = [force]
            forced = pipe.generate(req)
            root = workdir.claim_request_dir(self.settings, "steer")
        try:  # the folder is this request's until it is answered (workdir)
            with user_errors():
                outputs.write_outputs(plain, root / "unforced")
                outputs.write_outputs(forced, root / "forced")
            progress(0.45, desc="rendering the comparison")
            video = outputs.render_side_by_side(
                plain,
                root,
                labels=["unforced", f"forced M{module} S{state}"],
                name="unforced_vs_forced.mp4",
                samples=[plain.samples[0], forced.samples[0]],
            )
            h0 = outputs.render_heatmap(plain, 1, root / "unforced", title="state selection, sample 1, unforced")
            h1 = outputs.render_heatmap(
                forced, 1, root / "forced", title=f"state selection, sample 1, module {module} forced to state {state}"
            )
            note = inputs.steer_note(force, plain.seed, steering_effect(plain.samples[0], forced.samples[0], force, forced.fps))
            return str(video), str(h0), str(h1), str(root / "forced" / "sample_1.bvh"), note
        finally:
            workdir.release_request_dir(root)

    # -- training ------------------------------------------------------------------------------
    def corpus_updates(self):
        root = self.settings.data_root
        return gr.update(choices=safety.list_corpora(root)), gr.update(choices=safety.list_seg_folders(root))

    def start_training(
        self,
        source,
        corpus_folder,
        zip_file,
        seg_folder,
        epochs,
        batch_size,
        lr_g,
        lr_d,
        seed,
        activation,
        use_states,
        residual,
        use_gan,
        hidden,
        steps_per_epoch,
        rollout,
        run_name,
        configuration="default",
        progress=gr.Progress(),
    ):
        s = self.settings
        with user_errors():
            cfg = jobs.training_config(
                epochs,
                batch_size,
                lr_g,
                lr_d,
                seed,
                activation,
                use_states,
                residual,
                use_gan,
                hidden,
                steps_per_epoch,
                rollout,
                configuration=configuration,
            )
            self.trainer.ensure_idle()
            plan = jobs.plan_training(
                s, source, cfg, run_name, corpus_folder=corpus_folder, zip_file=zip_file, seg_folder=seg_folder, progress=progress
            )
            st = self.trainer.start(plan)
        return jobs.status_markdown(st)

    def stop_training(self):
        if not self.trainer.stop():
            return "No training job is running."
        return jobs.status_markdown(self.trainer.snapshot())

    def poll(self, last_version, known_models, current_model):
        """Timer tick: status, curves, table and (when a model appeared) the model picker."""
        st = self.trainer.snapshot()
        if st.version == last_version:
            return (gr.skip(),) * 8
        plot = None
        if st.rows:  # drawn once per finished epoch, whatever the number of sessions polling
            path = self.settings.work_dir / "training" / st.run / f"curves_{len(st.rows)}.png"
            plot = str(path if path.is_file() else jobs.loss_plot(st.rows, path, f"{st.run}: training curves"))
        labels = self.model_labels()
        picker = gr.skip() if labels == known_models else self.model_update(current_model)
        return (
            jobs.status_markdown(st),
            plot if plot else gr.skip(),
            jobs.loss_table(st.rows),
            picker,
            gr.update(interactive=not st.running),
            gr.update(interactive=st.running),
            st.version,
            labels,
        )

    def on_load(self, current_model):
        corpora, segs = self.corpus_updates()
        return self.model_update(current_model), corpora, segs, self.model_labels()


def _speech_inputs() -> SimpleNamespace:
    """The Generate tab's speech, its words (text or a timed transcript) and an optional rig."""
    audio = gr.Audio(sources=["upload", "microphone"], type="filepath", label="Speech", elem_id="speech")
    text = gr.Textbox(
        label="Words spoken (optional: aligned to the speech)",
        lines=2,
        placeholder="leave empty to use a transcript file or speech recognition",
        elem_id="text",
    )
    transcript = gr.File(
        label="...or a timed transcript (GENEA JSON or TextGrid)",
        file_types=[".json", ".TextGrid", ".textgrid"],
        type="filepath",
        height=140,
        elem_id="transcript",
    )
    with gr.Accordion("Your rig (optional): write the samples on your own BVH skeleton", open=False):
        rig = gr.File(
            label="Rig (BVH: hierarchy, names, channels, rest pose)",
            file_types=[".bvh"],
            type="filepath",
            height=110,
            elem_id="rig",
        )
        joint_map = gr.File(
            label="Joint map (JSON {part: joint name}, only if automatic mapping misses joints)",
            file_types=[".json"],
            type="filepath",
            height=110,
            elem_id="joint-map",
        )
    return SimpleNamespace(audio=audio, text=text, transcript=transcript, rig=rig, joint_map=joint_map)


def _sampling_inputs(app: CgvuApp, labels: list[str], speech: SimpleNamespace) -> SimpleNamespace:
    """The Generate tab's model, temperature, seed, samples, frame rate, the button and the examples."""
    with gr.Row():
        # custom values pass gradio's check so that API callers can name a model trained
        # after launch; the handlers accept only names in the registry (registry.model_path)
        model = gr.Dropdown(
            labels,
            value=labels[0] if labels else None,
            label="Model",
            scale=4,
            elem_id="model-picker",
            allow_custom_value=True,
        )
        refresh = gr.Button("Refresh", size="sm", scale=1)
    temperature = gr.Slider(
        *TEMPERATURE_SLIDER,
        value=app.default_temperature(labels[0] if labels else None),
        step=0.05,
        label="Temperature",
        info="state sampling temperature (the model's own meaning is shown once it loads)",
        elem_id="temperature",
    )
    with gr.Row():
        seed = gr.Number(0, precision=0, minimum=0, label="Seed", scale=3, elem_id="seed")
        new_seed = gr.Button("New seed", size="sm", scale=1)
    samples = gr.Slider(1, MAX_SAMPLES, value=3, step=1, label="Number of samples", elem_id="samples")
    with gr.Row():
        render = gr.Checkbox(True, label="Render videos and pictures", elem_id="render")
        bvh_fps = gr.Dropdown(
            [20, 24, 25, 30, 60],
            value=20,
            label="BVH frame rate (fps)",
            info="the model runs at 20 fps; other rates are resampled (slerp)",
            elem_id="bvh-fps",
        )
    go = gr.Button("Generate", variant="primary")
    examples = _examples()
    if examples:
        gr.Examples(examples, inputs=[speech.audio, speech.text], label="Example speech (espeak-ng)", cache_examples=False)
    return SimpleNamespace(
        model=model,
        refresh=refresh,
        temperature=temperature,
        seed=seed,
        new_seed=new_seed,
        samples=samples,
        render=render,
        bvh_fps=bvh_fps,
        go=go,
    )


def _generate_outputs() -> SimpleNamespace:
    """The Generate tab's outputs: 3D viewers, files, videos, heatmaps, words, stage times, result.json."""
    words_note = gr.Markdown("", label="Words note", elem_id="words-note")
    # each sample's animated GLB, drawn and turned by the browser itself (drag to turn,
    # scroll to zoom); it comes with the first answer, the videos follow. Unused viewers
    # are "hidden", not removed: a Model3D first shown by an update never draws (gradio 6.33)
    with gr.Row(elem_id="viewers"):
        viewers = [
            gr.Model3D(
                label=f"Sample {k + 1} in 3D (drag to turn)",
                visible="hidden",
                height=340,
                min_width=240,
                interactive=False,
                elem_id=f"viewer-{k + 1}",
            )
            for k in range(MAX_SAMPLES)
        ]
    with gr.Row():
        bvh_files = gr.File(label="BVH per sample", file_count="multiple", elem_id="bvh-files", interactive=False, scale=2)
        glb_files = gr.File(
            label="GLB per sample (animated glTF)",
            file_count="multiple",
            elem_id="glb-files",
            interactive=False,
            scale=2,
        )
        zip_file = gr.File(label="Everything (zip)", elem_id="zip-file", interactive=False, scale=1)
    sbs = gr.Video(label="All samples side by side", visible=False, elem_id="side-by-side")
    videos, heatmaps, sample_rows = [], [], []
    for k in range(MAX_SAMPLES):
        with gr.Row(elem_classes="sample-row", visible=False) as row:
            videos.append(gr.Video(label=f"Sample {k + 1}", scale=1, elem_id=f"video-{k + 1}"))
            heatmaps.append(gr.Image(label=f"States, sample {k + 1}", scale=2, type="filepath", elem_id=f"heatmap-{k + 1}"))
        sample_rows.append(row)
    wrists = gr.Image(label="Wrist trajectories", visible=False, type="filepath", elem_id="wrists")
    with gr.Row():
        words = gr.Dataframe(
            headers=["word", "start (s)", "end (s)"],
            label="Words",
            interactive=False,
            max_height=300,
            elem_id="words",
        )
        timings = gr.Dataframe(headers=["stage", "seconds"], label="Time per stage", interactive=False, elem_id="timings")
    with gr.Accordion("result.json", open=False):
        summary = gr.JSON(label="result.json")
    return SimpleNamespace(
        words_note=words_note,
        viewers=viewers,
        bvh_files=bvh_files,
        glb_files=glb_files,
        zip_file=zip_file,
        sbs=sbs,
        videos=videos,
        heatmaps=heatmaps,
        sample_rows=sample_rows,
        wrists=wrists,
        words=words,
        timings=timings,
        summary=summary,
    )


def _steer_panel() -> SimpleNamespace:
    """Steer a state: force one state of one module over a time range and regenerate sample 1."""
    with gr.Accordion("Steer a state: force it and regenerate sample 1 with the same seed", open=False):
        with gr.Row():
            # choices follow the picked model; custom values let API callers name any (checked)
            module = gr.Dropdown([], label="Module", elem_id="steer-module", allow_custom_value=True)
            state = gr.Dropdown([], label="State", elem_id="steer-state", allow_custom_value=True)
            start_s = gr.Number(0.5, label="From (s)", minimum=0, elem_id="steer-from")
            end_s = gr.Number(2.5, label="To (s)", minimum=0, elem_id="steer-to")
            steer_go = gr.Button("Force and regenerate", variant="primary")
        steer_info = gr.Markdown("", label="Model states")
        gr.Markdown("Sample 1: **unforced** (left) and **forced** (right), same seed")
        with gr.Row():
            compare = gr.Video(label="unforced vs forced", show_label=False, elem_id="compare")
            forced_bvh = gr.File(label="Forced sample BVH", elem_id="forced-bvh")
        with gr.Row():
            heat_plain = gr.Image(label="States, unforced", type="filepath", elem_id="heat-unforced")
            heat_forced = gr.Image(label="States, forced", type="filepath", elem_id="heat-forced")
        steer_note = gr.Markdown("", label="Steering note", elem_id="steer-note")

    return SimpleNamespace(
        steer_info=steer_info,
        steer_note=steer_note,
        module=module,
        state=state,
        start_s=start_s,
        end_s=end_s,
        steer_go=steer_go,
        compare=compare,
        forced_bvh=forced_bvh,
        heat_plain=heat_plain,
        heat_forced=heat_forced,
    )


def _corpus_picker(settings: AppSettings) -> SimpleNamespace:
    """The Train tab's corpus (a folder under the data root, a zip, a SeG folder) and configuration."""
    gr.Markdown(
        f"Corpora are read from the data root `{settings.data_root}` only. Trained models "
        f"go to `{settings.models_dir}` and appear in the Generate tab's model picker."
    )
    source = gr.Radio(list(SOURCES), value=SOURCES[0], label="Corpus", elem_id="source")
    with gr.Row(equal_height=True):
        corpus_folder = gr.Dropdown(
            safety.list_corpora(settings.data_root),
            label="Corpus folder (relative to the data root)",
            allow_custom_value=True,
            elem_id="corpus-folder",
            scale=3,
        )
        seg_folder = gr.Dropdown(
            safety.list_seg_folders(settings.data_root),
            label="SeG folder (with bvh/ and SeG_list.xlsx)",
            allow_custom_value=True,
            visible=False,
            elem_id="seg-folder",
            scale=3,
        )
        corpus_zip = gr.File(
            label="Corpus zip (Audio/, Motion/, Transcripts/, splits.json)",
            file_types=[".zip"],
            type="filepath",
            visible=False,
            height=120,
            elem_id="corpus-zip",
            scale=3,
        )
        refresh_corpora = gr.Button("Refresh folders", size="sm", scale=1)
    configuration = gr.Dropdown(
        list(PRESETS),
        value="default",
        elem_id="configuration",
        label="Configuration: the shipped default's recipe, the paper as printed, "
        "or a Fig. 4 ablation (picking one fills in its settings below; a value changed there applies on top)",
    )
    return SimpleNamespace(
        source=source,
        corpus_folder=corpus_folder,
        seg_folder=seg_folder,
        corpus_zip=corpus_zip,
        refresh_corpora=refresh_corpora,
        configuration=configuration,
    )


def _training_settings(app: CgvuApp, labels: list[str]) -> SimpleNamespace:
    """The Train tab's settings (filled in from the picked configuration), buttons, status and curves."""
    c0 = jobs.preset_controls("default")
    with gr.Row():
        epochs = gr.Number(c0["epochs"], precision=0, minimum=1, label="Epochs", elem_id="epochs")
        batch_size = gr.Number(c0["batch_size"], precision=0, minimum=1, label="Batch size", elem_id="batch-size")
        lr_g = gr.Number(c0["lr_g"], label="Generator learning rate", elem_id="lr-g")
        lr_d = gr.Number(c0["lr_d"], label="Discriminator learning rate", elem_id="lr-d")
        train_seed = gr.Number(c0["seed"], precision=0, minimum=0, label="Seed", elem_id="train-seed")
    with gr.Row():
        activation = gr.Radio(["sine", "relu"], value=c0["activation"], label="Activation", elem_id="activation")
        use_states = gr.Checkbox(c0["use_states"], label="States (SRRFC)", elem_id="use-states")
        residual = gr.Checkbox(c0["residual"], label="Residual connections", elem_id="residual")
        use_gan = gr.Checkbox(c0["use_gan"], label="Discriminator (GAN loss)", elem_id="use-gan")
    with gr.Accordion("Advanced", open=False):
        with gr.Row():
            hidden = gr.Number(c0["hidden"], precision=0, minimum=8, label="Hidden size", elem_id="hidden")
            steps = gr.Number(
                c0["steps_per_epoch"],
                precision=0,
                minimum=0,
                label="Steps per epoch (0: one pass over the data)",
                elem_id="steps",
            )
            rollout = gr.Number(c0["rollout"], precision=0, minimum=10, label="Rollout frames per window", elem_id="rollout")
            run_name = gr.Textbox("run", label="Run name", elem_id="run-name")
    with gr.Row():
        start = gr.Button("Start training", variant="primary")
        stop = gr.Button("Stop", variant="stop", interactive=False)
    train_status = gr.Markdown(jobs.status_markdown(app.trainer.snapshot()), label="Training status", elem_id="train-status")
    loss_img = gr.Image(label="Training curves", type="filepath", elem_id="loss-plot")
    loss_df = gr.Dataframe(headers=list(jobs.LOSS_COLUMNS), label="Losses per epoch", interactive=False)
    timer = gr.Timer(1.0)
    version = gr.State(-1)
    known = gr.State(labels)

    return SimpleNamespace(
        epochs=epochs,
        batch_size=batch_size,
        lr_g=lr_g,
        lr_d=lr_d,
        train_seed=train_seed,
        activation=activation,
        use_states=use_states,
        residual=residual,
        use_gan=use_gan,
        hidden=hidden,
        steps=steps,
        rollout=rollout,
        run_name=run_name,
        start=start,
        stop=stop,
        train_status=train_status,
        loss_img=loss_img,
        loss_df=loss_df,
        timer=timer,
        version=version,
        known=known,
    )


def _model_tab() -> SimpleNamespace:
    """The Model tab: the picked model's card, curves and figures."""
    card_curve = gr.Image(label="Training curves (from the checkpoint)", type="filepath", elem_id="card-curve")
    card_md = gr.Markdown("", elem_id="model-card")
    card_figs = gr.Gallery(
        label="Figures of the model card",
        columns=1,
        height="auto",
        object_fit="contain",
        visible=False,
        elem_id="card-figures",
    )

    return SimpleNamespace(card_curve=card_curve, card_md=card_md, card_figs=card_figs)


def _wire_generate(app: CgvuApp, settings: AppSettings, u: SimpleNamespace) -> None:
    """The Generate tab's events: generate, new seed, steer, the model picker."""
    gen_inputs = [
        u.audio,
        u.text,
        u.transcript,
        u.model,
        u.seed,
        u.samples,
        u.temperature,
        u.render,
        u.bvh_fps,
        u.rig,
        u.joint_map,
    ]
    gen_outputs = [
        u.bvh_files,
        u.zip_file,
        u.summary,
        u.words,
        u.words_note,
        u.timings,
        u.sbs,
        u.wrists,
        *u.videos,
        *u.heatmaps,
        *u.sample_rows,
    ]
    gen_outputs += [u.glb_files, *u.viewers]  # after the rows: the API's earlier outputs keep their places
    u.go.click(
        app.generate,
        gen_inputs,
        gen_outputs,
        api_name="generate",
        concurrency_limit=settings.generate_concurrency,
        concurrency_id="generate",
    )
    u.new_seed.click(app.new_seed, None, u.seed, api_name="new_seed", queue=False)
    u.steer_go.click(
        app.steer,
        [u.audio, u.text, u.transcript, u.model, u.seed, u.temperature, u.module, u.state, u.start_s, u.end_s],
        [u.compare, u.heat_plain, u.heat_forced, u.forced_bvh, u.steer_note],
        api_name="steer",
        # a concurrency group takes its lowest limit
        concurrency_limit=settings.generate_concurrency,
        concurrency_id="generate",
    )
    u.refresh.click(app.model_update, u.model, u.model, api_visibility="private", queue=False)
    u.model.change(app.model_info, u.model, [u.module, u.state, u.steer_info, u.temperature], api_visibility="private")
    u.model.change(app.card, u.model, [u.card_md, u.card_curve, u.card_figs], api_visibility="private")


def _wire_training(app: CgvuApp, u: SimpleNamespace) -> None:
    """The Train tab's events: corpus source, configuration, start, stop, the progress timer."""
    u.refresh_corpora.click(app.corpus_updates, None, [u.corpus_folder, u.seg_folder], api_visibility="private")
    u.source.change(
        lambda src: [gr.update(visible=src == s) for s in SOURCES],
        u.source,
        [u.corpus_folder, u.corpus_zip, u.seg_folder],
        api_visibility="private",
        queue=False,
    )
    train_controls = [u.epochs, u.batch_size, u.lr_g, u.lr_d, u.train_seed, u.activation, u.use_states, u.residual, u.use_gan]
    train_controls += [u.hidden, u.steps, u.rollout]  # in jobs.preset_controls' order
    u.configuration.change(
        lambda c: list(jobs.preset_controls(c).values()) if c in PRESETS else [gr.update()] * len(train_controls),
        u.configuration,
        train_controls,
        api_visibility="private",
        queue=False,
    )
    u.start.click(
        app.start_training,
        [
            u.source,
            u.corpus_folder,
            u.corpus_zip,
            u.seg_folder,
            u.epochs,
            u.batch_size,
            u.lr_g,
            u.lr_d,
            u.train_seed,
            u.activation,
            u.use_states,
            u.residual,
            u.use_gan,
            u.hidden,
            u.steps,
            u.rollout,
            u.run_name,
            u.configuration,
        ],
        u.train_status,
        api_name="start_training",
    )
    u.stop.click(app.stop_training, None, u.train_status, api_name="stop_training", queue=False)
    u.timer.tick(
        app.poll,
        [u.version, u.known, u.model],
        [u.train_status, u.loss_img, u.loss_df, u.model, u.start, u.stop, u.version, u.known],
        show_progress="hidden",
        api_visibility="private",
        concurrency_limit=None,
    )


def _wire_page_load(demo: gr.Blocks, app: CgvuApp, u: SimpleNamespace) -> None:
    """What the page fills in when it opens: the model list, corpora, the picked model's states and card."""
    demo.load(app.on_load, u.model, [u.model, u.corpus_folder, u.seg_folder, u.known], api_visibility="private")
    demo.load(app.model_info, u.model, [u.module, u.state, u.steer_info, u.temperature], api_visibility="private")
    demo.load(app.card, u.model, [u.card_md, u.card_curve, u.card_figs], api_visibility="private")


def build_app(settings: AppSettings | None = None) -> gr.Blocks:
    settings = settings or AppSettings.from_env()
    app = CgvuApp(settings)
    labels = app.model_labels()
    with gr.Blocks(
        title="cgvu: speech to gesture", analytics_enabled=False, delete_cache=(1800, int(settings.output_max_age_s))
    ) as demo:
        demo.cgvu = app  # the handlers, for tests and scripts
        gr.Markdown(
            "# cgvu: speech to 3D gesture\nCGVU (Pang et al., GENEA 2020): speech and its words in, "
            "several sampled gestures out, as BVH and videos. English speech only."
        )
        with gr.Tabs():
            with gr.Tab("Generate", id="generate"):
                with gr.Row():
                    with gr.Column(scale=1, min_width=320):
                        u = _speech_inputs()
                        vars(u).update(vars(_sampling_inputs(app, labels, u)))
                    with gr.Column(scale=2):
                        vars(u).update(vars(_generate_outputs()))
                vars(u).update(vars(_steer_panel()))
            with gr.Tab("Train", id="train"):
                vars(u).update(vars(_corpus_picker(settings)))
                vars(u).update(vars(_training_settings(app, labels)))
            with gr.Tab("Model", id="model"):
                vars(u).update(vars(_model_tab()))
        _wire_generate(app, settings, u)
        _wire_training(app, u)
        _wire_page_load(demo, app, u)
    demo.queue(default_concurrency_limit=1, max_size=64)
    return demo


def launch_options(settings: AppSettings) -> dict:
    """launch() arguments: local only, no share link, an upload limit, nothing extra served
    (outputs are returned from the app's own work folder; the data and models are blocked).

    The host and port are ``GRADIO_SERVER_NAME`` and ``GRADIO_SERVER_PORT`` where set (a Hugging
    Face Space sets 0.0.0.0 and 7860); unset, 127.0.0.1 and the first free port from 7860."""
    port = os.environ.get("GRADIO_SERVER_PORT")
    return dict(
        server_name=os.environ.get("GRADIO_SERVER_NAME") or "127.0.0.1",
        server_port=int(port) if port else None,
        share=False,
        max_file_size=f"{settings.max_upload_mb}mb",
        allowed_paths=[],
        blocked_paths=[str(settings.data_root.resolve()), str(settings.models_dir.resolve())],
        show_error=True,
        css=CSS,
        footer_links=["api"],
    )


demo = build_app()

if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    limit_malloc_arenas(2)  # before the worker threads start (see its docstring)
    _settings = demo.cgvu.settings
    # Imports and warm-up finish before the server answers: nothing of it runs beside the first
    # requests (a warm-up thread importing matplotlib at the same time as a request made that request
    # fail; cgvu.eval.load found it). The app starts a few seconds later and its first answer is fast.
    _t = import_request_modules()
    _t += warm_up(_settings.checkpoint)
    logging.getLogger("cgvu.app").info("ready after %.1f s of imports and warm-up", _t)
    demo.launch(**launch_options(_settings))
