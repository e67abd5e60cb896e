"""What an RL agent observes: the observation and action options (`EnvOptions`) and the `ObservationEncoder`
shared by the environments and by a trained policy played as a controller.

Observation (`EnvOptions.observation`), every value scaled so its usual range is about [−1, 1]:
- "seed" (17 values, the seed paper's): impurity, ΔT_IRC and tank holdup by their bounds in
  `benchmark.constraints` (lower → −1, upper → +1), tank flow by ±10 mol/s, the next 12 hourly mean prices as
  (p − 100)/100 (p in currency/MWh), time of day t as t/12 − 1; clipped to ±100.
- "suite" (default; 21 + number of actions): the same plant values and time, the prices squashed as
  arcsinh((p − 100)/100) (a −700 to 4 900 /MWh crisis day stays within ±5, while 0–200 /MWh spans ±0.88),
  ``price_hours`` hourly means (12 by default, up to 24: a look-ahead to the day's end; hours beyond the forecast
  repeat its last), then the sump holdup by its bounds (an integrator the direct agent moves through F_drain),
  the tank's deviation from its terminal target as arcsinh(h / 34 560 mol) (±1 at ≈2.4 %: the precision the
  terminal target asks for, where the bound-scaled tank moves 0.03), and the previous action. Time of day already
  says how long to the day's end, where the terminal condition applies. With ``price_context`` (default) two more
  squashed prices: this quarter hour's and the mean of the forecast to the day's end. They are the two sides of
  the load-shifting trade the reward pays each step (power now against stored product valued at the day's mean
  price, `agents.rewards`), which the hourly means give only blurred (an hour's mean) and cut off (12 hours).
  Clipped to ±5 (`SUITE_OBS_LIMIT`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from benchmark.constraints import TERMINAL_TANK_MOL, path_constraint
from benchmark.controller import Observation
from benchmark.options import options_from_mapping
from benchmark.scenarios import OBSERVATION_HOURS
from benchmark.units import CONTROL_INTERVAL_S, STEPS_PER_DAY

SEED_OBS_LIMIT = 100.0
SUITE_OBS_LIMIT = 5.0
PRICE_CENTRE = 100.0  # currency/MWh
PRICE_SCALE = 100.0  # currency/MWh
TANK_FLOW_SCALE_MOL_S = 10.0
TANK_DEVIATION_SCALE_MOL = 34_560.0  # 2 % of the terminal target
QUARTERS_PER_HOUR = 4
LOOKAHEAD_QUARTERS = OBSERVATION_HOURS * QUARTERS_PER_HOUR  # 48: the prices the seed observation averages
OBSERVATION_KINDS = ("suite", "seed")
ACTION_KINDS = ("centred", "seed", "setpoint", "levels", "rank_pairs", "rank_share", "rank_rule", "rank_ends")


@dataclass(frozen=True)
class EnvOptions:
    """What the agent sees and what its action means (module docstring)."""

    observation: str = "suite"
    price_hours: int = OBSERVATION_HOURS
    action: str = "centred"
    action_scale: float = 1.0
    price_context: bool = True  # the suite observation's price now and mean price to the day's end
    # "levels": the number of discrete actions (odd: the two ends of the range, the centre, evenly between).
    levels: int = 5
    # A setpoint action: hold the setpoint where the tank can still reach its terminal target (`agents.actions`).
    terminal_guard: bool = False

    def __post_init__(self) -> None:
        if self.observation not in OBSERVATION_KINDS:
            raise ValueError(f"unknown observation {self.observation!r}; valid: {', '.join(OBSERVATION_KINDS)}")
        if self.action not in ACTION_KINDS:
            raise ValueError(f"unknown action {self.action!r}; valid: {', '.join(ACTION_KINDS)}")
        if not (isinstance(self.price_hours, int) and 1 <= self.price_hours <= 24):
            raise ValueError(f"price_hours must be an integer in [1, 24], got {self.price_hours!r}")
        if not 0.0 < self.action_scale <= 1.0:
            raise ValueError(f"action_scale must be in (0, 1], got {self.action_scale!r}")
        if self.action not in ("centred", "setpoint", "levels") and self.action_scale != 1.0:
            raise ValueError("action_scale applies to centred actions only")
        if self.observation == "seed" and self.price_hours != OBSERVATION_HOURS:
            raise ValueError(f"the seed observation has {OBSERVATION_HOURS} price hours")
        if not isinstance(self.price_context, bool):
            raise ValueError(f"price_context must be true or false, got {self.price_context!r}")
        if not isinstance(self.terminal_guard, bool):
            raise ValueError(f"terminal_guard must be true or false, got {self.terminal_guard!r}")
        if not (isinstance(self.levels, int) and self.levels >= 3 and self.levels % 2 == 1):
            raise ValueError(f"levels must be an odd integer >= 3 (the range's ends and its centre), got "
                             f"{self.levels!r}")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | EnvOptions | None) -> EnvOptions:
        if isinstance(options, EnvOptions):
            return options
        return options_from_mapping(cls, options, "observation/action")

    def record(self) -> dict[str, Any]:
        """The options as a plain dict; ``levels`` only where the action is discrete and ``terminal_guard`` only
        where it is on (so an agent's record is what it was before either existed)."""
        record = asdict(self)
        if self.action != "levels":
            del record["levels"]
        if not self.terminal_guard:
            del record["terminal_guard"]
        return record


def _bounds_affine(name: str) -> tuple[float, float]:
    c = path_constraint(name)
    return (c.lower + c.upper) / 2, (c.upper - c.lower) / 2


# (centre, half-width) of each plant-output entry of the observation.
_OUTPUT_SCALING: tuple[tuple[str, float, float], ...] = (
    ("impurity_ppm", *_bounds_affine("impurity")),
    ("dt_irc_k", *_bounds_affine("dt_irc")),
    ("n_tank_mol", *_bounds_affine("tank")),
    ("f_tank_mol_s", 0.0, TANK_FLOW_SCALE_MOL_S),
)
_SUMP_SCALING = _bounds_affine("sump")


def hourly_prices(forecast: np.ndarray, hours: int = OBSERVATION_HOURS) -> np.ndarray:
    """Means of the next ``hours`` hours' quarter-hour prices; a forecast shorter than that repeats its last
    value. For 12 hours equals `Scenario.observation_prices(step)` for `forecast = scenario.forecast(step, ...)`."""
    f = np.asarray(forecast, dtype=float)
    quarters = hours * QUARTERS_PER_HOUR
    if f.shape[0] < min(quarters, LOOKAHEAD_QUARTERS):
        raise ValueError(f"the observation needs a forecast of >= {LOOKAHEAD_QUARTERS} quarter hours, got {f.shape}")
    if f.shape[0] < quarters:
        f = np.concatenate([f, np.full(quarters - f.shape[0], f[-1])])
    return f[:quarters].reshape(hours, QUARTERS_PER_HOUR).mean(axis=1)


def squash_prices(prices: np.ndarray) -> np.ndarray:
    """arcsinh((p − 100) / 100): linear near typical prices, logarithmic for crisis and negative ones."""
    return np.arcsinh((np.asarray(prices, dtype=float) - PRICE_CENTRE) / PRICE_SCALE)


def encode_observation(outputs: Mapping[str, float], forecast: np.ndarray, time_s: float) -> np.ndarray:
    """The seed's normalised 17-vector (see the module docstring for the scaling)."""
    plant = [(outputs[name] - centre) / half for name, centre, half in _OUTPUT_SCALING]
    prices = (hourly_prices(forecast) - PRICE_CENTRE) / PRICE_SCALE
    vector = np.concatenate([plant, prices, [time_s / 3600.0 / 12.0 - 1.0]])
    return np.clip(vector, -SEED_OBS_LIMIT, SEED_OBS_LIMIT).astype(np.float32)


def price_context(forecast: np.ndarray, time_s: float) -> np.ndarray:
    """This quarter hour's price and the mean price from now to the day's end (the forecast's first
    96 − step values; the day's last interval sees its own price twice)."""
    f = np.asarray(forecast, dtype=float)
    left = max(1, STEPS_PER_DAY - round(time_s / CONTROL_INTERVAL_S))
    return np.array([f[0], f[:left].mean()])


def suite_observation(outputs: Mapping[str, float], forecast: np.ndarray, time_s: float,
                      previous_action: np.ndarray, price_hours: int = OBSERVATION_HOURS,
                      with_price_context: bool = True) -> np.ndarray:
    """The suite's observation, unclipped (see the module docstring)."""
    plant = [(outputs[name] - centre) / half for name, centre, half in _OUTPUT_SCALING]
    sump = (outputs["sump_holdup_mol"] - _SUMP_SCALING[0]) / _SUMP_SCALING[1]
    tank_dev = np.arcsinh((outputs["n_tank_mol"] - TERMINAL_TANK_MOL) / TANK_DEVIATION_SCALE_MOL)
    context = squash_prices(price_context(forecast, time_s)) if with_price_context else np.empty(0)
    return np.concatenate([plant, squash_prices(hourly_prices(forecast, price_hours)),
                           [time_s / 3600.0 / 12.0 - 1.0, sump, tank_dev], context,
                           np.asarray(previous_action, float)])


class ObservationEncoder:
    """The observation of `EnvOptions` for an agent with ``n_actions`` actions."""

    def __init__(self, options: EnvOptions, n_actions: int, feature_names: tuple[str, ...] = ()) -> None:
        self.options, self.n_actions = options, n_actions
        self.with_features = bool(feature_names) and options.observation != "seed"
        self.n_features = len(feature_names)
        hours = options.price_hours
        prices = tuple(f"price_h{h}" for h in range(hours))
        plant = tuple(name for name, _, _ in _OUTPUT_SCALING)
        if options.observation == "seed":
            self.names = (*plant, *prices, "time_of_day_h")
            self.limit = SEED_OBS_LIMIT
        else:
            actions = tuple(f"previous_action_{i}" for i in range(n_actions))
            context = ("price_now", "price_to_day_end") if options.price_context else ()
            self.names = (*plant, *prices, "time_of_day_h", "sump_holdup_mol", "tank_deviation", *context,
                          *actions, *(feature_names if self.with_features else ()))
            self.limit = SUITE_OBS_LIMIT

    def __call__(self, observation: Observation, previous_action: np.ndarray,
                 features: np.ndarray | None = None) -> np.ndarray:
        """The observation; ``features`` are the action map's (`agents.actions.ActionMap.features`), appended to
        the suite observation (the seed's 17 values stay the seed paper's)."""
        if self.options.observation == "seed":
            return encode_observation(observation.outputs, observation.forecast, observation.time_s)
        vector = suite_observation(observation.outputs, observation.forecast, observation.time_s,
                                   previous_action, self.options.price_hours, self.options.price_context)
        if self.with_features:
            if features is None or len(features) != self.n_features:
                raise ValueError(f"the action map adds {self.n_features} values to the observation, got "
                                 f"{0 if features is None else len(features)}")
            vector = np.concatenate([vector, features])
        return np.clip(vector, -self.limit, self.limit).astype(np.float32)
