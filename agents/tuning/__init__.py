"""Fair, recorded hyperparameter tuning of the RL agents: one Optuna study per variant, every variant with the same
trial budget, scored on the validation days only (never the test days), stored beside the result store.

``python -m benchmark tune --agent rl_lmpc --algo TD3 --env '{}' --steps 10000 --trials 50`` tunes one `Variant`
(a trained agent, an SB3 algorithm, env options, a step budget and, with ``--reward``, reward options; the study's
name encodes them all, so variants never share a study). Running the same command again continues the study up to
``--trials`` trials; ``tune --show`` prints the studies, or one study's trials, values, best parameters and budget.

`space` holds the search spaces and `Variant`, `trials` a trial where it trains and the median rule that prunes it,
`references` the validation references the trials score against, `study` the studies and `tune`, `display` what
``tune --show`` prints.
"""

from agents.tuning.display import show
from agents.tuning.references import ensure_references
from agents.tuning.space import Variant, search_space, train_kwargs
from agents.tuning.study import open_storage, tune
from agents.tuning.trials import CompletedTrial, MedianRule, MedianStop

__all__ = [
    "CompletedTrial",
    "MedianRule",
    "MedianStop",
    "Variant",
    "ensure_references",
    "open_storage",
    "search_space",
    "show",
    "train_kwargs",
    "tune",
]
