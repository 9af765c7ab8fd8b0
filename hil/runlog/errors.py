"""The run log's error: what a user can get wrong or meet (a path, a dead writer)."""

from __future__ import annotations


class RunLogError(RuntimeError):
    """The run log cannot be opened or used (the message says why and what to do)."""
