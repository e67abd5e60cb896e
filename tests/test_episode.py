"""The episode's checks of the controller protocol: reset before act, an Action of four finite inputs."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.controller import Action, ControllerConfig, Observation, make_controller
from benchmark.episode import PlayedController, initial_state, run_episode
from benchmark.plant import PlantParameters, evaluate_outputs
from benchmark.scenarios import Scenario, get_set
from benchmark.units import STEPS_PER_DAY

PARAMS = PlantParameters()


@pytest.fixture(scope="module")
def day() -> Scenario:
    return get_set("epex3")[0]


def _observation(day: Scenario) -> Observation:
    state, inputs = initial_state(PARAMS, day)
    return Observation(0, 0.0, evaluate_outputs(PARAMS, state, inputs), state, inputs,
                       day.forecast(0, STEPS_PER_DAY + 48))


class Recorder:
    """Records the calls it gets; its reset fails while ``fail_reset``."""

    name = "recorder"

    def __init__(self, fail_reset: bool = False) -> None:
        self.calls: list[str] = []
        self.fail_reset = fail_reset

    def reset(self, scenario: Scenario) -> None:
        self.calls.append("reset")
        if self.fail_reset:
            raise RuntimeError("cannot start the day")

    def act(self, observation: Observation) -> Action:
        self.calls.append("act")
        return Action(inputs=np.asarray(observation.previous_inputs, dtype=float))


@pytest.mark.parametrize("name", ["steady_state", "lmpc"])
def test_act_before_reset_is_refused_with_one_message_for_every_controller(name, day):
    played = PlayedController(make_controller(ControllerConfig(name, PARAMS)))
    with pytest.raises(RuntimeError, match=rf"^{name}: act called before reset"):
        played.act(_observation(day))
    played.reset(day)
    assert played.act(_observation(day)).inputs.shape == (4,)


def test_a_reset_that_failed_leaves_no_day_to_act_in(day):
    recorder = Recorder(fail_reset=True)
    played = PlayedController(recorder)
    with pytest.raises(RuntimeError, match="cannot start the day"):
        played.reset(day)
    with pytest.raises(RuntimeError, match="recorder: act called before reset"):
        played.act(_observation(day))
    assert recorder.calls == ["reset"]  # the controller itself never saw the act


def test_the_episode_resets_before_the_first_act_and_a_failed_reset_fails_it(day):
    recorder = Recorder()
    result = run_episode(recorder, day, PARAMS, steps=3)
    assert result.status == "ok" and recorder.calls == ["reset", "act", "act", "act"]
    failed = run_episode(Recorder(fail_reset=True), day, PARAMS, steps=3)
    assert failed.status == "failed" and failed.error.startswith("step 0: RuntimeError: cannot start the day")
