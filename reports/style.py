"""How the report looks: the headless backend and seaborn theme, a fixed order and colour per controller, the
currency label of prices, and the table styling every section shares."""

from __future__ import annotations

import html
from collections.abc import Iterable

import matplotlib

matplotlib.use("Agg")  # headless: figures are rendered to PNG, never shown in a window

import pandas as pd
import seaborn as sns

# Plot order: the baselines from simplest to the perfect-information bound, then the RL agents, then the rest.
CONTROLLER_ORDER = ("steady_state", "lmpc", "rule_lmpc", "sbm", "enmpc", "direct_rl", "rl_lmpc")

sns.set_theme(style="whitegrid", context="notebook")


def ordered_controllers(names: Iterable[str]) -> list[str]:
    unique = set(names)
    known = [c for c in CONTROLLER_ORDER if c in unique]
    return known + sorted(unique - set(known))


def controller_palette(names: Iterable[str]) -> dict[str, tuple[float, float, float]]:
    """A fixed colour per controller, so a controller looks the same in every figure."""
    ordered = ordered_controllers(names)
    colours = sns.color_palette("tab10", n_colors=max(10, len(ordered)))
    fixed = {name: colours[i] for i, name in enumerate(CONTROLLER_ORDER)}
    spare = iter(colours[len(CONTROLLER_ORDER) :] + colours)
    return {name: fixed[name] if name in fixed else next(spare) for name in ordered}


def market_currency(market: str) -> str:
    """A market's price currency, or a neutral word for a market the suite does not know (a user's CSV)."""
    from benchmark.scenarios import get_market

    try:
        return get_market(market).currency
    except ValueError:
        return "currency"


def currency_of(scenarios: Iterable[str]) -> str:
    """The price currency of the run's scenarios (from their market), or a neutral word when they differ."""
    currencies = {market_currency(name.split("/", 1)[0]) for name in scenarios}
    return currencies.pop() if len(currencies) == 1 else "currency"


def escaped_style(frame: pd.DataFrame, **format_options: object):
    """``frame.style`` with every text cell, row and column label HTML-escaped: controller and day names, errors
    and currencies come from users' files."""
    return (frame.style.format(escape="html", **format_options).format_index(escape="html", axis=0)
            .format_index(escape="html", axis=1))


def styled(frame: pd.DataFrame, caption: str, precision: int = 3, highlight: str | None = None):
    styler = escaped_style(frame, precision=precision, na_rep="–", thousands=None).set_caption(html.escape(caption))
    flags = [c for c in frame.columns if frame[c].dtype == bool]
    if flags:
        styler = styler.format(lambda v: "yes" if v else "", subset=flags)
    if highlight is not None and highlight in frame:

        def mark(row: pd.Series) -> list[str]:
            return ["background-color: #fde2e1" if bool(row[highlight]) else "" for _ in row]

        styler = styler.apply(mark, axis=1)
    return styler.set_table_styles(
        [
            {"selector": "caption", "props": "caption-side: top; font-weight: bold; text-align: left;"},
            {"selector": "th, td", "props": "padding: 2px 8px; text-align: right;"},
        ]
    )


def fixed(value: float, digits: int) -> str:
    """``value`` with ``digits`` decimals; a value that rounds to zero prints as 0, without a noise sign."""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text
