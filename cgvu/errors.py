"""The one class of errors that are the user's to fix: a file that cannot be read, a setting out
of range, a corpus that does not fit. The CLI and the app show a ``UserError`` as its one-line
message; anything else is a bug and shows as one (its traceback under ``-v`` and in the app's log).

Each module's own error class derives from it (``cgvu.pipeline.GenerationError``,
``cgvu.checkpoint.CheckpointError``, ``cgvu.bvh.BVHError``, ...); those that were ``ValueError``
before still are, so ``except ValueError`` goes on catching them."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in what the user gave (input, settings, files): the message says what and how to
    fix it, in one line."""


class ConfigError(UserError, ValueError):
    """A configuration field of the wrong type or out of range (cgvu.config), or settings that do
    not fit together or with the data."""


class InputError(UserError, ValueError):
    """A setting or an input of a command that does not fit (an option's value, a file's contents)."""


class CorpusError(UserError, ValueError):
    """A corpus that cannot be used; the message lists every problem found."""
