"""The `Scenario`: one day of actual prices on the 15-minute grid and what a controller may forecast of it.

A scenario holds one calendar day (STEPS_PER_DAY quarter hours) of prices, the next day's first 12 h
(`lookahead_prices`, for end-of-day horizons) and the previous day (for persistence forecasts). `forecast` gives
the perfect, noisy (random-walk-like error) or persistence view of the prices at a decision step; equality and
hashing go through `content_hash`, which covers every field.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, fields, replace
from datetime import date, datetime

import numpy as np
import numpy.typing as npt

from benchmark.metrics import INVENTORY_PRICES
from benchmark.plant.parameters import PlantParameters
from benchmark.units import CONTROL_INTERVAL_S, STEPS_PER_DAY

FloatArray = npt.NDArray[np.float64]

STEP_MINUTES = int(CONTROL_INTERVAL_S // 60)  # an int: it sizes reshapes and repeats
STEP_HOURS = CONTROL_INTERVAL_S / 3600
LOOKAHEAD_STEPS = 48
OBSERVATION_HOURS = 12
FORECAST_KINDS = ("perfect", "noisy", "persistence")
# Where every episode starts and what the reference holds: the cost-optimal steady state at demand (default), or
# the seed paper's nominal point (40 mol/s, xi_tur 0.05, xi_top 0.52, sump at M_S0).
OPERATING_POINTS = ("economic", "nominal")
# A scenario's plant defaults are the plant's: nominal product and seed tank hold-up.
DEFAULT_DEMAND_MOL_S = PlantParameters.demand_mol_s
DEFAULT_INITIAL_TANK_MOL = PlantParameters.tank_initial_mol
# Random-walk-like day-ahead forecast error: 5/MWh after 1 h, 17/MWh after 12 h, 24/MWh after 24 h.
DEFAULT_NOISE_PER_SQRT_H = 5.0


def _frozen_array(values: object, name: str, length: int) -> FloatArray:
    # A private copy (freezing must not leak to the caller); + 0.0 turns -0.0 into 0.0 for hashing.
    arr = np.array(values, dtype=np.float64) + 0.0
    if arr.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(arr)))} NaN/inf value(s)")
    arr.setflags(write=False)
    return arr


def _finite_float(value: object, name: str, minimum: float) -> float:
    out = float(value)  # type: ignore[arg-type]
    if not math.isfinite(out) or out < minimum:
        raise ValueError(f"{name} must be a finite number >= {minimum}, got {value!r}")
    return out


@dataclass(frozen=True, eq=False)
class Scenario:
    """One day of prices in `currency`/MWh on the 15-minute grid.

    Equality and hashing go through `content_hash` (numpy arrays have no usable `==` for dataclasses).
    `noise_eur_per_mwh_per_sqrt_h` is in the scenario's currency despite its name: the noisy forecast error at
    lead time L hours has standard deviation noise * sqrt(L).
    """

    market: str
    day: date
    currency: str
    prices: FloatArray = field(repr=False)
    lookahead_prices: FloatArray = field(repr=False)
    previous_day_prices: FloatArray = field(repr=False)
    forecast_kind: str = "perfect"
    forecast_seed: int = 0
    demand_mol_s: float = DEFAULT_DEMAND_MOL_S
    initial_tank_mol: float = DEFAULT_INITIAL_TANK_MOL
    noise_eur_per_mwh_per_sqrt_h: float = DEFAULT_NOISE_PER_SQRT_H
    operating_point: str = "economic"
    # The statistic of the day's prices its end-of-day inventories are valued at (`benchmark.metrics`).
    inventory_price: str = "mean"

    def __post_init__(self) -> None:
        if not isinstance(self.market, str) or not self.market:
            raise ValueError(f"market must be a non-empty string, got {self.market!r}")
        if not isinstance(self.currency, str) or not self.currency:
            raise ValueError(f"currency must be a non-empty string, got {self.currency!r}")
        if not isinstance(self.day, date) or isinstance(self.day, datetime):
            raise ValueError(f"day must be a datetime.date, got {self.day!r}")
        if self.forecast_kind not in FORECAST_KINDS:
            raise ValueError(f"forecast_kind must be one of {FORECAST_KINDS}, got {self.forecast_kind!r}")
        if self.operating_point not in OPERATING_POINTS:
            raise ValueError(f"operating_point must be one of {OPERATING_POINTS}, got {self.operating_point!r}")
        if self.inventory_price not in INVENTORY_PRICES:
            raise ValueError(f"inventory_price must be one of {INVENTORY_PRICES}, got {self.inventory_price!r}")
        if not isinstance(self.forecast_seed, int | np.integer) or isinstance(self.forecast_seed, bool):
            raise ValueError(f"forecast_seed must be an int, got {self.forecast_seed!r}")
        if self.forecast_seed < 0:  # numpy seed sequences reject negative entropy
            raise ValueError(f"forecast_seed must be >= 0, got {self.forecast_seed}")
        set_ = object.__setattr__  # frozen: normalise once at construction
        set_(self, "forecast_seed", int(self.forecast_seed))
        set_(self, "prices", _frozen_array(self.prices, "prices", STEPS_PER_DAY))
        set_(
            self,
            "lookahead_prices",
            _frozen_array(self.lookahead_prices, "lookahead_prices", LOOKAHEAD_STEPS),
        )
        set_(
            self,
            "previous_day_prices",
            _frozen_array(self.previous_day_prices, "previous_day_prices", STEPS_PER_DAY),
        )
        set_(self, "demand_mol_s", _finite_float(self.demand_mol_s, "demand_mol_s", 0.0))
        set_(self, "initial_tank_mol", _finite_float(self.initial_tank_mol, "initial_tank_mol", 0.0))
        set_(
            self,
            "noise_eur_per_mwh_per_sqrt_h",
            _finite_float(self.noise_eur_per_mwh_per_sqrt_h, "noise_eur_per_mwh_per_sqrt_h", 0.0),
        )

    @property
    def name(self) -> str:
        return f"{self.market}/{self.day.isoformat()}"

    @property
    def content_hash(self) -> str:
        """sha256 (first 16 hex chars) over every field, arrays by their little-endian float64 bytes."""
        digest = hashlib.sha256()
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                payload = value.astype("<f8").tobytes()
            elif isinstance(value, date):
                payload = value.isoformat().encode()
            else:
                payload = repr(value).encode()
            # Length prefixes keep field boundaries unambiguous.
            digest.update(f"{f.name}:{len(payload)}:".encode())
            digest.update(payload)
        return digest.hexdigest()[:16]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.content_hash == other.content_hash

    def __hash__(self) -> int:
        return int(self.content_hash, 16)

    @property
    def actual_prices(self) -> FloatArray:
        """The 144 actual prices from the start of the day to the end of the lookahead."""
        return np.concatenate([self.prices, self.lookahead_prices])

    @property
    def daily_spread(self) -> float:
        return float(self.prices.max() - self.prices.min())

    @property
    def negative_quarter_hours(self) -> int:
        return int(np.count_nonzero(self.prices < 0))

    def forecast(self, step: int, horizon: int) -> FloatArray:
        """Prices visible at decision `step` (0..95) for quarter hours step .. step + horizon - 1."""
        available = STEPS_PER_DAY + LOOKAHEAD_STEPS - step
        if not 0 <= step < STEPS_PER_DAY:
            raise ValueError(f"step must be in 0..{STEPS_PER_DAY - 1}, got {step}")
        if not 1 <= horizon <= available:
            raise ValueError(f"horizon must be in 1..{available} at step {step}, got {horizon}")
        targets = slice(step, step + horizon)
        if self.forecast_kind == "persistence":
            # Target t's price 24 h earlier is index t of [previous day, today].
            return np.concatenate([self.previous_day_prices, self.prices])[targets]
        actual = self.actual_prices[targets]
        if self.forecast_kind == "perfect":
            return actual
        rng = np.random.default_rng([self.forecast_seed, step, self.day.toordinal()])
        # Draw for all available targets so a shorter horizon is a prefix of a longer one.
        shocks = rng.standard_normal(available)[:horizon]
        lead_h = np.arange(horizon) * STEP_HOURS
        return actual + shocks * self.noise_eur_per_mwh_per_sqrt_h * np.sqrt(lead_h)

    def observation_prices(self, step: int) -> FloatArray:
        """Hourly means of `forecast(step, 48)`: the 12-value price part of the RL observation."""
        per_hour = 60 // STEP_MINUTES
        return (
            self.forecast(step, OBSERVATION_HOURS * per_hour)
            .reshape(OBSERVATION_HOURS, per_hour)
            .mean(axis=1)
        )

    def with_forecast(self, kind: str, seed: int = 0) -> Scenario:
        return replace(self, forecast_kind=kind, forecast_seed=seed)
