"""The one controller contract: actions, their bus commands, the reference controllers and run_episode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hdt_service.sim  # noqa: F401  (registers the envs)
from hdt_service.eval.episodes import run_episode, run_episodes, summarise
from hdt_service.planning.controller import Action, ActionError, Controller
from hdt_service.planning.reference import REFERENCE, make_reference
from hdt_service.sim.env import EnvConfig, HRCEnv
from hdt_service.twin import schema as s


def test_action_command_is_the_step_scaled_by_beta() -> None:
    a = Action(np.array([1.0, -0.5, 0.0, 0.0, 0.0, 0.2]), gripper=1.0, controller="test")
    cmd = a.to_command(t_ns=1, seq=2, beta_pos_m=0.02, beta_rot_rad=0.1)
    assert cmd.mode == "ee_delta" and cmd.controller == "test" and cmd.gripper == 0.0  # closed
    assert cmd.ee_delta == pytest.approx((0.02, -0.01, 0.0, 0.0, 0.0, 0.02))
    assert s.decode(s.encode(cmd), s.RobotCommand) == cmd


def test_a_hold_is_a_stop_command_and_a_zero_step() -> None:
    a = Action.hold("ssm", closed=True)
    assert a.to_command(t_ns=1, seq=1).mode == "stop"
    np.testing.assert_array_equal(a.to_array(), [0, 0, 0, 0, 0, 0, 1])


def test_action_values_are_clipped_to_the_unit_box() -> None:
    a = Action.from_array(np.array([3.0, -3.0, 0.5, 0.0, 0.0, 0.0, 0.2]))
    np.testing.assert_allclose(a.to_array(), [1.0, -1.0, 0.5, 0.0, 0.0, 0.0, 1.0])


@pytest.mark.parametrize(("vector", "message"), [(np.zeros(6), r"shape \(7,\)"), (np.full(7, np.inf), "finite")])
def test_bad_actions_are_refused_with_the_reason(vector, message) -> None:
    with pytest.raises(ActionError, match=message):
        Action.from_array(vector)


@pytest.mark.parametrize("name", REFERENCE)
def test_every_reference_policy_is_a_controller(name) -> None:
    ctrl = make_reference(name, EnvConfig())
    assert isinstance(ctrl, Controller) and ctrl.name == name


def test_unknown_controller_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match="scripted"):
        make_reference("telepathic")


def test_run_episode_measures_a_wrapped_env_and_times_the_decisions() -> None:
    env = gym.make("hdt/ButtonPress-v0", human="none")
    r = run_episode(env, make_reference("scripted", env.unwrapped.cfg), seed=0)
    assert r.success and not r.collision and r.task == "button_press" and r.controller == "scripted"
    assert 0 < r.steps < env.unwrapped.max_steps and r.completion_time_s == pytest.approx(r.steps * 0.1)
    assert 0 < r.decision_ms_p50 <= r.decision_ms_p99


def test_a_seeded_random_controller_repeats_its_episode() -> None:
    env = HRCEnv("drawer_open", human="none", max_steps=30)
    a, b = (run_episode(env, make_reference("random"), seed=4) for _ in range(2))
    assert a.total_reward == b.total_reward and a.deviation_m == b.deviation_m


def test_summary_rates_are_fractions_of_the_episodes() -> None:
    env = HRCEnv("pick_place", human="static")
    m = summarise(run_episodes(env, make_reference("reckless", env.cfg), range(3)))
    assert m["episodes"] == 3 and m["collision_rate"] == 1.0 and m["success_rate"] == 0.0
    assert np.isnan(m["completion_time_s"])  # no episode succeeded
