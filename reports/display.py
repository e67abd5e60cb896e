"""What a notebook cell shows and how: the item types (markdown text, tables, a `NamedFigure`) and `show`, which
displays them and saves each figure as ``fig_<name>.png`` in the report directory."""

from __future__ import annotations

import io
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
from matplotlib.figure import Figure

FIGURE_DPI = 110  # sharp enough for a README, small enough to keep the HTML light (≈100 kB a figure)


@dataclass(frozen=True)
class NamedFigure:
    """A figure and the file stem it is saved under (``fig_<name>.png``)."""

    name: str
    figure: Figure


Item = str | pd.DataFrame | NamedFigure | object  # str = markdown; Styler and others are shown as they are


def figure_png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=FIGURE_DPI, bbox_inches="tight")
    return buffer.getvalue()


def show(items: Iterable[Item], out_dir: str | Path | None = None) -> None:
    """Display items in a notebook: markdown, HTML tables and PNG figures (saved as ``fig_<name>.png``)."""
    from IPython.display import HTML, Image, Markdown, display

    for item in items:
        if isinstance(item, NamedFigure):
            png = figure_png(item.figure)
            plt.close(item.figure)
            if out_dir is not None:
                (Path(out_dir) / f"fig_{item.name}.png").write_bytes(png)
            display(Image(data=png, format="png"))
        elif isinstance(item, str):
            display(Markdown(item))
        elif isinstance(item, pd.DataFrame) or hasattr(item, "to_html"):
            display(HTML(item.to_html()))
        else:
            display(item)
