"""What a generation leaves behind: files (``write``), videos (``render``) and pictures (``plots``)."""

from cgvu.outputs.write import generate_to_dir, render_outputs, write_outputs

__all__ = ["generate_to_dir", "render_outputs", "write_outputs"]
