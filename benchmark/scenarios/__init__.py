"""Price scenarios: days of real market prices on the 15-minute grid, the named sets of them, and user price files.

`scenario` holds the `Scenario` type and its forecasts, `days` cuts a series into complete days, `markets` the
bundled series in `benchmark/data/prices/`, `sets` the named sets and `price_file` the user CSVs;
`resolve_scenarios` takes a set name, one bundled day (``epex_da/2023-07-15``) or such a file's path, so a file
works wherever a set name does. The bundled markets have a fixed train/test split by date:

| market | train | test |
|---|---|---|
| epex_da, epex_id3 | 2023-01-01 .. 2023-12-31 | 2024-01-01 .. 2024-12-31 |
| belgium_da | 2022-07-01 .. 2023-06-30 | 2023-07-01 .. 2024-07-29 |
| ercot_dam, ercot_rtm | 2024-06-01 .. 2024-11-30 | 2024-12-01 .. 2025-03-27 |
"""

from benchmark.scenarios.days import MINUTES_PER_DAY, DailyPrices, daily_grid, scenario_for_day
from benchmark.scenarios.markets import (
    DEFAULT_MARKET,
    MARKETS,
    PRICE_DIR,
    Market,
    get_market,
    load_market_scenarios,
    market_days,
)
from benchmark.scenarios.price_file import (
    DST_HOURS,
    PRICE_LIMIT_PER_MWH,
    UNKNOWN_CURRENCY,
    PriceFile,
    PriceFileError,
    PriceFileWarning,
    SkippedDays,
    load_price_file,
    read_price_file,
)
from benchmark.scenarios.scenario import (
    DEFAULT_DEMAND_MOL_S,
    DEFAULT_INITIAL_TANK_MOL,
    DEFAULT_NOISE_PER_SQRT_H,
    FORECAST_KINDS,
    LOOKAHEAD_STEPS,
    OBSERVATION_HOURS,
    OPERATING_POINTS,
    STEP_HOURS,
    STEP_MINUTES,
    FloatArray,
    Scenario,
)
from benchmark.scenarios.sets import (
    DEFAULT_SET_MARKETS,
    SCENARIO_SETS,
    SELECTORS,
    SPLITS,
    SUBSET_DAYS,
    MixedSet,
    ScenarioSet,
    Selector,
    Split,
    build_set,
    day_type_of,
    get_set,
    list_sets,
    market_day_types,
    resolve_scenarios,
    set_day_types,
    set_summary,
    single_day,
    summarize,
)

__all__ = [
    "DEFAULT_DEMAND_MOL_S",
    "DEFAULT_INITIAL_TANK_MOL",
    "DEFAULT_MARKET",
    "DEFAULT_NOISE_PER_SQRT_H",
    "DEFAULT_SET_MARKETS",
    "DST_HOURS",
    "FORECAST_KINDS",
    "LOOKAHEAD_STEPS",
    "MARKETS",
    "MINUTES_PER_DAY",
    "OBSERVATION_HOURS",
    "OPERATING_POINTS",
    "PRICE_DIR",
    "PRICE_LIMIT_PER_MWH",
    "SCENARIO_SETS",
    "SELECTORS",
    "SPLITS",
    "STEP_HOURS",
    "STEP_MINUTES",
    "SUBSET_DAYS",
    "UNKNOWN_CURRENCY",
    "DailyPrices",
    "FloatArray",
    "Market",
    "MixedSet",
    "PriceFile",
    "PriceFileError",
    "PriceFileWarning",
    "Scenario",
    "ScenarioSet",
    "Selector",
    "SkippedDays",
    "Split",
    "build_set",
    "daily_grid",
    "day_type_of",
    "get_market",
    "get_set",
    "list_sets",
    "load_market_scenarios",
    "load_price_file",
    "market_day_types",
    "market_days",
    "read_price_file",
    "resolve_scenarios",
    "scenario_for_day",
    "set_day_types",
    "set_summary",
    "single_day",
    "summarize",
]
