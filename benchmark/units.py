"""The suite's time grid and unit conversions, one source each."""

from __future__ import annotations

CONTROL_INTERVAL_S = 900.0  # one control interval, 15 min [SEED]
STEPS_PER_DAY = 96  # intervals of an episode: one day [SEED]
J_PER_MWH = 3.6e9
