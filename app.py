"""The cgvu Gradio app: speech (+ words) -> sampled 3D gestures, state steering, training, model cards.

    python app.py          # http://127.0.0.1:7860, on the shipped default model

Widgets and wiring only: one function per part of the page, then the events; the handlers are
cgvu.app.handlers (settings from CGVU_* environment variables: cgvu.app.settings, docs/app.md).
``demo`` is built at import; it launches only under ``__main__``.

Endpoints (gradio_client): /generate, /steer, /new_seed, /start_training, /stop_training; see
the README for their arguments.
"""

from __future__ import annotations

import logging
import os
from types import SimpleNamespace

os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"  # before gradio is imported: no telemetry

import gradio as gr  # noqa: E402

from cgvu.app import jobs, safety  # noqa: E402
from cgvu.app.handlers import SOURCES, TEMPERATURE_SLIDER, CgvuApp, examples  # noqa: E402
from cgvu.app.settings import AppSettings, import_request_modules, limit_malloc_arenas, warm_up  # noqa: E402
from cgvu.config import MAX_SAMPLES, PRESETS  # noqa: E402

CSS = ".sample-row {align-items: flex-start}"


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
    clips = examples()
    if clips:
        gr.Examples(clips, inputs=[speech.audio, speech.text], label="Example speech (espeak-ng)", cache_examples=False)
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
