"""How the figures of ``hil paper`` and ``hil report`` are written: resolution and format,
one place for both (``--dpi``, ``--format``).

The style is the process's (:func:`use`); ``hil paper``'s worker processes are handed it
with their jobs and set it themselves. A figure's file keeps its name with the format's
suffix (``theta_x.png`` becomes ``theta_x.svg``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from matplotlib.figure import Figure

#: The formats a figure can be written in (matplotlib's vector and raster backends).
FORMATS: tuple[str, ...] = ("png", "pdf", "svg")
#: Resolution bounds, dots per inch.
DPI_RANGE = (30, 1200)


@dataclass(frozen=True, slots=True)
class FigureStyle:
    """Resolution (dpi; for a vector format, of its raster parts) and file format."""

    dpi: int = 150
    fmt: str = "png"

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise ValueError(f"figure format {self.fmt!r}: choose one of {', '.join(FORMATS)}")
        lo, hi = DPI_RANGE
        if isinstance(self.dpi, bool) or not isinstance(self.dpi, int) or not lo <= self.dpi <= hi:
            raise ValueError(f"figure dpi {self.dpi!r}: give a whole number in [{lo}, {hi}]")


_style = FigureStyle()


def use(style: FigureStyle) -> None:
    """Write this process's figures in ``style`` from now on."""
    global _style
    _style = style


def current() -> FigureStyle:
    """This process's figure style."""
    return _style


def save(fig: Figure, path: Path) -> Path:
    """Lay out, write and close ``fig`` at ``path`` in the current style; the path written
    (its suffix the format's)."""
    import matplotlib.pyplot as plt

    out = Path(path).with_suffix("." + _style.fmt)
    fig.tight_layout()
    fig.savefig(out, dpi=_style.dpi, format=_style.fmt)
    plt.close(fig)
    return out
