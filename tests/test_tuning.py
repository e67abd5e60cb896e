"""Hyperparameter tuning (`agents.tuning`, `python -m benchmark tune`): search spaces that build every algorithm,
studies that store, resume and show their trials, the median rule applied where a trial trains.

The studies here train nothing: an injected training function scores a trial from its parameters at once, and the
validation references are made-up cells of a temporary store (no eNMPC). One real training checks that
`agents.training.train` stops where its ``should_stop`` says."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import optuna
import pandas as pd
import pytest
from optuna.samplers import RandomSampler
from optuna.trial import TrialState
from stored import short_training

from agents import sb3, tuning
from agents.training import TrainingResult, train, validation_scenarios
from agents.tuning import CompletedTrial, MedianRule, MedianStop, Variant
from benchmark.cli import main
from benchmark.records import TRAJECTORY_COLUMNS, CellRecord
from benchmark.store import Store
from benchmark.training import stored_references

# --------------------------------------------------------------------------------------------- search spaces


class _TinyEnv(gym.Env):
    """The smallest environment an SB3 model can be built on (never stepped)."""

    def __init__(self, discrete: bool) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(5) if discrete else gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(3, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(3, dtype=np.float32), 0.0, True, False, {}


@pytest.mark.parametrize("algo", [cls.__name__ for cls in sb3.ALGORITHMS.values()])
def test_every_algorithm_has_a_search_space_whose_samples_build_the_model(algo):
    space = tuning.search_space(algo, 10_000)
    cls = sb3.algorithm_class(algo)
    accepted = set(sb3.constructor_parameters(cls))
    env = _TinyEnv(discrete=algo in sb3.DISCRETE_ONLY)
    study = optuna.create_study(sampler=RandomSampler(seed=0))
    for _ in range(3):
        kwargs = tuning.train_kwargs(algo, study.ask(fixed_distributions=space).params)
        args = sb3.hyperparameters(algo, overrides=kwargs["algo_kwargs"])
        assert set(args) <= accepted, set(args) - accepted
        sigma = kwargs.get("action_noise_sigma")
        if sigma is not None:
            args["action_noise"] = sb3.action_noise(algo, 1, sigma)
        cls("MlpPolicy", env, device="cpu", **args)


def test_a_trial_overrides_the_table_and_keeps_its_policy_arguments():
    params = {"learning_rate": 5e-4, "batch_size": 128, "train_freq": 4, "tau": 0.01, "gamma": 0.99,
              "net_width": 128, "net_depth": 3, "action_noise_sigma": 0.2}
    kwargs = tuning.train_kwargs("td3", params)
    assert kwargs["action_noise_sigma"] == 0.2
    assert kwargs["algo_kwargs"] == {"learning_rate": 5e-4, "batch_size": 128, "train_freq": 4, "tau": 0.01,
                                     "gamma": 0.99, "gradient_steps": 4,  # one update per step, batched by 4
                                     "policy_kwargs": {"net_arch": [128, 128, 128]}}
    built = sb3.hyperparameters("TD3", overrides=kwargs["algo_kwargs"])
    assert built["policy_kwargs"] == {"net_arch": [128, 128, 128], "optimizer_kwargs": {"fused": True}}
    dqn = tuning.train_kwargs("DQN", {"train_freq": 8, "net_width": 64, "net_depth": 1})["algo_kwargs"]
    assert "gradient_steps" not in dqn and dqn["policy_kwargs"]["net_arch"] == [64]


def test_rollouts_longer_than_the_budget_are_not_searched():
    assert tuning.search_space("PPO", 600)["n_steps"].choices == (256, 512)
    with pytest.raises(ValueError, match="below PPO's shortest rollout"):
        tuning.search_space("PPO", 100)


# --------------------------------------------------------------------------------------------- variants


def test_variants_study_apart_and_equal_options_study_together():
    levels5 = Variant.of("rl_lmpc", "QRDQN", {"action": "levels", "levels": 5})
    names = {levels5.study_name, Variant.of("rl_lmpc", "QRDQN", {"action": "levels", "levels": 7}).study_name,
             Variant.of("rl_lmpc", "DQN", {"action": "levels"}).study_name, Variant.of("rl_lmpc").study_name,
             Variant.of("direct_rl").study_name, Variant.of("rl_lmpc", steps=20_000).study_name}
    assert len(names) == 6
    assert levels5.study_name == 'rl_lmpc QRDQN steps=10000 env={"action":"levels","levels":5}'
    # The defaults spelled out, or the algorithm in other letters, are the same variant.
    assert Variant.of("rl_lmpc", "td3", {"action": "centred", "price_hours": 12}) == Variant.of("rl_lmpc")


def test_what_cannot_be_tuned_is_refused_with_its_reason():
    with pytest.raises(ValueError, match="unknown agent 'lmpc'; valid agents: direct_rl, rl_lmpc"):
        Variant.of("lmpc")
    with pytest.raises(ValueError, match="unknown RL algorithm 'DQNX'"):
        Variant.of("rl_lmpc", "DQNX")
    with pytest.raises(ValueError, match="unknown observation/action option"):
        Variant.of("rl_lmpc", env={"obs": "seed"})
    with pytest.raises(ValueError, match="TD3 acts continuously"):
        Variant.of("rl_lmpc", "TD3", {"action": "levels"})
    with pytest.raises(ValueError, match="not above TD3's learning_starts = 1000"):
        Variant.of("rl_lmpc", steps=1_000)


def test_the_command_line_names_an_unknown_agent_or_algorithm_in_one_line(capsys, tmp_path):
    store = str(tmp_path / "s.db")
    for args, text in ((["--agent", "magic"], "unknown agent 'magic'"), (["--agent", "rl_lmpc", "--algo", "X"],
                                                                          "unknown RL algorithm 'X'")):
        assert main(["tune", *args, "--trials", "2", "--store", store]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"error: {text}") and len(err.splitlines()) == 1
    assert not list(tmp_path.iterdir())  # refused before any file was made


# --------------------------------------------------------------------------------------------- pruning


def _completed(*curves: dict[int, float]) -> tuple[CompletedTrial, ...]:
    return tuple(CompletedTrial(max(c.values()), tuple(c.items())) for c in curves)


def test_the_median_rule_stops_a_trial_below_the_median_of_the_completed_trials():
    completed = _completed(*({1_000: v, 2_000: v + 10} for v in (0.0, 5.0, 10.0, 15.0, 20.0)))  # medians 10, 20
    stop = MedianStop(MedianRule(), completed, eval_every=1_000)
    assert not stop(1_000, 12.0)
    assert stop(2_016, 11.0)  # the best so far, 12, is below 20 (at the evaluation's multiple of eval_every)
    assert stop.intermediate == {1_000: 12.0, 2_000: 12.0} and stop.fired
    assert MedianStop(MedianRule(), completed, 1_000)(1_000, 9.0)
    # Fewer completed trials than the rule's startup trials: no trial is stopped.
    assert not MedianStop(MedianRule(), completed[:4], 1_000)(1_000, -100.0)


def test_the_median_rule_is_optunas(tmp_path):
    """The rule applied where a trial trains says what Optuna's MedianPruner says in the tuning's own study."""
    completed = _completed(*({500: v, 1_000: 2 * v} for v in (3.0, 1.0, 4.0, 1.0, 5.0, 9.0)))
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.MedianPruner())
    for t in completed:
        study.add_trial(optuna.trial.create_trial(value=t.value, intermediate_values=dict(t.intermediate)))
    for scores in ((2.0, 4.0), (4.0, 6.0), (5.0, 7.0), (3.0, 10.0)):
        trial, stop = study.ask(), MedianStop(MedianRule(), completed, 500)
        for step, score in zip((500, 1_000), scores, strict=True):
            trial.report(max(scores[: step // 500]), step)
            assert stop(step, score) == trial.should_prune(), (scores, step)
            if stop.fired:
                break
        study.tell(trial, state=TrialState.FAIL)


def test_training_stops_where_should_stop_says(day, references):
    asked = []

    def stop_at_once(timesteps: int, score: float) -> bool:
        asked.append((timesteps, score))
        return True

    result = train(**short_training(steps=1_000, learning_starts=50), seed=0, train_scenarios=[day],
                   eval_scenarios=[day], references=references, should_stop=stop_at_once)
    # Asked once, at the first candidate (not the untrained step 0); one more step, and no final evaluation.
    assert asked == [(100, result.curve["eval_savings_pct"].iloc[1])]
    assert list(result.curve["timesteps"]) == [0, 100] and result.timesteps == 101 and not result.interrupted


# --------------------------------------------------------------------------------------------- studies


def _write_references(store_path, days) -> None:
    store = Store(store_path)
    for i, day in enumerate(days):
        for controller, cost in (("steady_state", 1_000.0 + i), ("enmpc", 900.0 + i)):
            kpis = {"adjusted_cost": cost, "energy_mwh": 10.0, "mean_abs_price": 100.0}
            store.write_cell(CellRecord(f"{controller}-{day.name}", controller, day.name, day.content_hash, 0,
                                        {"options": {}}, "ok", None, 1.0, kpis,
                                        pd.DataFrame(columns=list(TRAJECTORY_COLUMNS))), None)


@pytest.fixture
def store(tmp_path):
    path = tmp_path / "results" / "benchmark.db"
    _write_references(path, validation_scenarios())
    return path


class FakeTraining:
    """A training that takes no time: its capture climbs to a level set by the learning rate (best at 1e-3), or
    the level ``scores`` gives its seed; every evaluation asks ``should_stop``. Records what it was given."""

    def __init__(self, scores: dict[int, float] | None = None, fail: dict[int, BaseException] | None = None):
        self.scores, self.fail, self.calls = scores or {}, fail or {}, []

    def __call__(self, agent, algo, steps, seed, *, eval_scenarios, eval_every, references, env_options, reward,
                 progress, should_stop, algo_kwargs, action_noise_sigma=None):
        self.calls.append({"seed": seed, "days": [d.name for d in eval_scenarios], "references": references,
                           "env": env_options, "reward": reward, "algo_kwargs": algo_kwargs,
                           "sigma": action_noise_sigma})
        if seed in self.fail:
            raise self.fail[seed]
        level = self.scores.get(seed, 50.0 - 20.0 * abs(math.log10(algo_kwargs["learning_rate"]) + 3.0))
        timesteps, best, last = 0, -math.inf, math.nan
        for timesteps in range(eval_every, steps + 1, eval_every):
            last = level * timesteps / steps
            best = max(best, last)
            if should_stop(timesteps, last):
                timesteps += 1
                break
        return TrainingResult(agent, algo, seed, steps, timesteps, pd.DataFrame(), b"", b"", timesteps, best, last,
                              False, 0.5, 0.1, tuple(d.name for d in eval_scenarios), {})


def _tune(store, trials, fake, variant=None):
    return tuning.tune(variant or Variant.of("rl_lmpc", steps=2_000), trials, store, "inline", 1, eval_every=500,
                       train_fn=fake, log=lambda line: None)


def test_a_study_stores_its_trials_resumes_to_more_and_shows_them(store, capsys):
    fake = FakeTraining()
    first = _tune(store, 2, fake)
    assert (first.counted, first.told, first.failed, first.interrupted) == (2, 2, 0, False)
    assert (store.parent / "benchmark-tune.db").is_file()  # beside the result store
    call = fake.calls[0]
    assert call["days"] == [d.name for d in validation_scenarios()] and len(call["references"]) == 10
    assert call["references"] == stored_references(store, validation_scenarios())
    assert call["env"] == {} and call["sigma"] is not None
    again = _tune(store, 3, fake)
    assert (again.counted, again.told) == (3, 1)
    assert _tune(store, 3, fake).told == 0  # the budget is reached: nothing to do
    assert [c["seed"] for c in fake.calls] == [1_000, 1_001, 1_002]
    rates = [c["algo_kwargs"]["learning_rate"] for c in fake.calls]
    assert len(set(rates)) == 3  # the resumed study did not sample its first trial again

    assert main(["tune", "--show", "--store", str(store)]) == 0
    listing = capsys.readouterr().out
    assert "rl_lmpc TD3 steps=2000 env={}" in listing and "3/3" in listing
    assert main(["tune", "--show", "--agent", "rl_lmpc", "--steps", "2000", "--store", str(store)]) == 0
    shown = capsys.readouterr().out
    assert "budget: 3 trials × 2000 steps = 6000 env steps; 3 trials done" in shown
    rows = [line.split() for line in shown.splitlines() if line.split()[:1] in (["0"], ["1"], ["2"])]
    assert [row[:2] for row in rows] == [["0", "COMPLETE"], ["1", "COMPLETE"], ["2", "COMPLETE"]]
    assert [row[4] for row in rows] == ["1000", "1001", "1002"]  # the seeds
    best = max(range(3), key=lambda i: 50.0 - 20.0 * abs(math.log10(rates[i]) + 3.0))
    assert f"best: trial {best}," in shown and "learning_rate = " in shown
    assert main(["tune", "--show", "--agent", "rl_lmpc", "--store", str(store)]) == 2  # steps=10000: no study
    assert "no study 'rl_lmpc TD3 steps=10000 env={}'" in capsys.readouterr().err


def test_a_trial_below_the_median_is_pruned_and_its_values_recorded(store):
    fake = FakeTraining(scores={1_000 + n: 10.0 * (n + 1) for n in range(5)} | {1_005: 1.0})
    _tune(store, 6, fake)
    study = optuna.load_study(study_name=Variant.of("rl_lmpc", steps=2_000).study_name,
                              storage=tuning.open_storage(store))
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 5 + [TrialState.PRUNED]
    assert trials[0].intermediate_values == {500: 2.5, 1_000: 5.0, 1_500: 7.5, 2_000: 10.0}
    assert trials[5].intermediate_values == {500: 0.25}  # below the median there, 7.5: stopped at once
    assert trials[5].user_attrs["timesteps"] == 501


def test_a_failed_trial_is_recorded_and_an_interrupted_one_does_not_count(store):
    fake = FakeTraining(fail={1_000: RuntimeError("boom"), 1_002: KeyboardInterrupt()})
    summary = _tune(store, 4, fake)
    assert (summary.counted, summary.told, summary.failed, summary.interrupted) == (2, 2, 1, True)
    storage = tuning.open_storage(store)
    trials = optuna.load_study(study_name=summary.study, storage=storage).get_trials()
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE, TrialState.FAIL]
    assert trials[0].user_attrs["error"] == "RuntimeError: boom" and "error" not in trials[2].user_attrs
    optuna.load_study(study_name=summary.study, storage=storage).ask()  # left running by a process killed
    fake.fail = {}
    resumed = _tune(store, 4, fake)
    assert (resumed.counted, resumed.told, resumed.interrupted) == (4, 2, False)
    states = [t.state for t in optuna.load_study(study_name=summary.study, storage=storage).get_trials()]
    assert states == [TrialState.FAIL, TrialState.COMPLETE, TrialState.FAIL, TrialState.FAIL, TrialState.COMPLETE,
                      TrialState.COMPLETE]
    shown = tuning.show(store, Variant.of("rl_lmpc", steps=2_000))
    assert shown.count("INTERRUPTED") == 2 and "trial 0 failed: RuntimeError: boom" in shown


def test_a_study_refuses_trials_that_would_not_compare(store):
    _tune(store, 1, FakeTraining())
    with pytest.raises(ValueError, match="was started with another eval_every"):
        tuning.tune(Variant.of("rl_lmpc", steps=2_000), 2, store, "inline", 1, eval_every=250,
                    train_fn=FakeTraining(), log=lambda line: None)


def test_missing_references_are_computed_for_the_missing_days_only(tmp_path):
    days = validation_scenarios()
    path = tmp_path / "s.db"
    _write_references(path, days[1:])
    asked, lines = [], []

    def compute(missing):
        asked.append([d.name for d in missing])
        _write_references(path, missing)

    references = tuning.ensure_references(path, days, compute, lines.append)
    assert asked == [[days[0].name]] and [r.scenario for r in references] == [d.name for d in days]
    assert (f"python -m benchmark run --controller steady_state,enmpc --scenarios {days[0].name} --run-id "
            f"validation-references --store {path}") in lines[0]


def test_a_reward_variant_studies_apart_and_trains_with_its_reward(store):
    default, valued = Variant.of("rl_lmpc", steps=2_000), Variant.of("rl_lmpc", steps=2_000,
                                                                      reward={"shaping": "value"})
    assert default.study_name == 'rl_lmpc TD3 steps=2000 env={}'  # as before rewards could be tuned with
    assert valued.study_name == default.study_name + ' reward={"shaping":"value"}'
    assert "reward" not in default.record() and valued.record()["reward"] == {"shaping": "value"}
    for bad, match in (({"shaping": "tank"}, "unknown shaping"), ({"weight": 1.0}, "weight")):
        with pytest.raises(ValueError, match=match):
            Variant.of("rl_lmpc", reward=bad)
    fake = FakeTraining()
    _tune(store, 2, fake, valued)
    assert [call["reward"] for call in fake.calls] == [{"shaping": "value"}] * 2
    _tune(store, 1, fake := FakeTraining(), default)
    assert fake.calls[0]["reward"] is None  # the default reward, as a run trains it
