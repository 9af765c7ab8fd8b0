"""Progress for the long commands (``hil paper``, ``hil paper --over-bus``, ``hil report``):
a tqdm bar on a terminal, nothing when the output is piped or captured.

The bar goes to standard error, so that ``--json`` on standard output stays clean; it is
shown only when standard error is a TTY (``tqdm``'s ``disable=None`` rule).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import IO, TypeVar

T = TypeVar("T")


def progress(items: Iterable[T], total: int, desc: str, unit: str = "run",
             stream: IO[str] | None = None) -> Iterator[T]:
    """``items``, with a progress bar on ``stream`` (default standard error) when it is a
    terminal; unchanged otherwise."""
    out = sys.stderr if stream is None else stream
    if not (hasattr(out, "isatty") and out.isatty()):
        yield from items
        return
    from tqdm import tqdm  # only for a terminal

    with tqdm(items, total=total, desc=desc, unit=unit, file=out, leave=False,
              dynamic_ncols=True) as bar:
        yield from bar
