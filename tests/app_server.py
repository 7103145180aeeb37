"""Launch the app on a free local port for the browser and client tests."""

from __future__ import annotations

import contextlib
import socket
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def launched_app(base: Path, checkpoint: Path):
    """The app with its models, data root and outputs under ``base``; yields (url, demo)."""
    import app as app_module
    from cgvu.app.settings import AppSettings

    settings = AppSettings.from_env(
        checkpoint=checkpoint, models_dir=base / "models", data_root=base / "data", work_dir=base / "work"
    )
    demo = app_module.build_app(settings)
    port = free_port()
    demo.launch(prevent_thread_lock=True, quiet=True, **{**app_module.launch_options(settings), "server_port": port})
    try:
        yield f"http://127.0.0.1:{port}/", demo
    finally:
        demo.close()
