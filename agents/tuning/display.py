"""What ``tune --show`` prints: the studies of a store, or one study's trials, best parameters and budget."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import optuna
import pandas as pd
from optuna.trial import TrialState

from agents.tuning.space import Variant, train_kwargs
from agents.tuning.study import counts, open_storage, storage_path


def trials_frame(study: optuna.Study) -> pd.DataFrame:
    """One row per trial: number, state, best validation capture (a pruned trial's when it stopped), final
    capture, seed, steps trained, wall time, parameters."""
    rows = []
    for t in study.get_trials(deepcopy=False):
        attrs = t.user_attrs
        state = "INTERRUPTED" if t.state == TrialState.FAIL and "error" not in attrs else t.state.name
        wall = attrs.get("wall_time_s")
        rows.append({"trial": t.number, "state": state,
                     "capture_pct": _number(t.value) if t.state in (TrialState.COMPLETE, TrialState.PRUNED)
                     else math.nan,
                     "final_pct": _number(attrs.get("final_capture_pct")), "seed": _count(attrs.get("seed")),
                     "steps": _count(attrs.get("timesteps")), "wall_min": _number(wall) / 60, **t.params})
    return pd.DataFrame(rows)


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def _count(value: Any) -> str:
    return "–" if value is None else str(int(value))


def _budget_line(study: optuna.Study) -> str:
    steps = study.user_attrs["variant"]["steps"]
    trials = study.user_attrs.get("trials", 0)
    frozen = study.get_trials(deepcopy=False)
    counted = sum(counts(t) for t in frozen)
    used = sum(int(t.user_attrs.get("timesteps") or 0) for t in frozen if counts(t))
    return (f"budget: {trials} trials × {steps} steps = {trials * steps} env steps; {counted} trials done, "
            f"{used} env steps used (pruned trials stop early)")


def show_study(study: optuna.Study, path: Path) -> str:
    attrs = study.user_attrs
    rule = attrs["pruner"]["median"]
    lines = [f"study {study.study_name} in {path}",
             f"validation days: {', '.join(name for name, _ in attrs['validation_days'])}; an evaluation every "
             f"{attrs['eval_every']} steps",
             f"TPE (seed {attrs['sampler']['tpe_seed']} + trial), median pruning ({rule['n_startup_trials']} "
             f"startup trials, {rule['n_warmup_steps']} warm-up steps); trial n trains seed "
             f"{attrs['training_seed']} + n",
             _budget_line(study)]
    frame = trials_frame(study)
    if frame.empty:
        return "\n".join([*lines, "no trials yet"])
    with pd.option_context("display.max_rows", 1_000, "display.max_columns", 100):
        lines.append(frame.to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="–"))
    for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
        if "error" in t.user_attrs:
            lines.append(f"trial {t.number} failed: {t.user_attrs['error']}")
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if complete:
        best = max(complete, key=lambda t: t.value)
        params = ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                           for k, v in sorted(best.params.items()))
        lines.append(f"best: trial {best.number}, validation capture {best.value:.2f} % (seed "
                     f"{best.user_attrs.get('seed')}): {params}")
        lines.append(f"as train() arguments: {json.dumps(train_kwargs(attrs['variant']['algo'], best.params))}")
    return "\n".join(lines)


def show_studies(storage: optuna.storages.BaseStorage, path: Path) -> str:
    rows = []
    for summary in sorted(optuna.get_all_study_summaries(storage), key=lambda s: s.study_name):
        study = optuna.load_study(study_name=summary.study_name, storage=storage)
        frozen = study.get_trials(deepcopy=False)
        states = [t.state for t in frozen if counts(t)]
        complete = [t.value for t in frozen if t.state == TrialState.COMPLETE]
        steps = study.user_attrs.get("variant", {}).get("steps", 0)
        trials = study.user_attrs.get("trials", 0)
        rows.append({"study": summary.study_name, "trials": f"{len(states)}/{trials}",
                     "complete": states.count(TrialState.COMPLETE), "pruned": states.count(TrialState.PRUNED),
                     "failed": states.count(TrialState.FAIL), "best_pct": max(complete) if complete else math.nan,
                     "budget_env_steps": trials * steps})
    if not rows:
        return f"no studies in {path}"
    frame = pd.DataFrame(rows)
    text = f"studies in {path}\n" + frame.to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="–")
    if frame["trials"].str.split("/").str[1].nunique() > 1 or frame["budget_env_steps"].nunique() > 1:
        text += "\nnote: the studies' budgets differ: compare variants tuned with the same --trials and --steps"
    return text


def show(store_path: str | Path, variant: Variant | None = None) -> str:
    """What ``tune --show`` prints: every study in the store's study database, or ``variant``'s in full."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(store_path, create=False)
    path = storage_path(store_path)
    if variant is None:
        return show_studies(storage, path)
    names = optuna.get_all_study_names(storage)
    if variant.study_name not in names:
        known = "; ".join(sorted(names)) or "none"
        raise ValueError(f"no study {variant.study_name!r} in {path} (studies: {known})")
    return show_study(optuna.load_study(study_name=variant.study_name, storage=storage), path)
