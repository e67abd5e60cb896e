"""What a notebook cell shows and how: the item types (markdown text, tables, a `NamedFigure`) and `show`, which
displays them and saves each figure as ``fig_<name>.png`` in the report directory."""

from __future__ import annotations

import html
import io
import re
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


# What lets text in Markdown become markup that acts: raw HTML (& < > become entities), code spans (backticks),
# links and images (brackets), and the backslash that would undo an escape; emphasis and headings only look.
_ACTIVE_MARKS = re.compile(r"([\\`\[\]])")


def _one_line(value: object) -> str:
    return re.sub(r"[\r\n]+", " ", str(value))  # a blank line would end the paragraph and what protects it


def md_text(value: object) -> str:
    """A user-supplied value (run id, controller or day name, option value, error) as literal Markdown text: no
    HTML, code span, link or image in it can act (a name like ``z`<img src=x onerror=...>` `` stays text)."""
    return html.escape(_ACTIVE_MARKS.sub(r"\\\1", _one_line(value)), quote=False)


def md_code(value: object) -> str:
    """``value`` as a code span, literal whatever it holds: fenced by more backticks than any run of them inside
    (CommonMark), so a backtick in a name cannot close it early; the renderer escapes its HTML."""
    text = _one_line(value)
    fence = "`" * (max((len(run) for run in re.findall(r"`+", text)), default=0) + 1)
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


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
