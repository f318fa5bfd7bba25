"""Policy folders as controllers (plain and residual), the training env, and the switcher built on them.

The policies here are untrained networks saved as a policy folder (no training in tests): what is
checked is the loading, the observation, the composition with the MPC and the folder's checks.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from hdt_service.planning.controller import Action
from hdt_service.planning.factory import make_controller
from hdt_service.planning.ppo import (
    PlanningEnv,
    PolicyConfig,
    PolicyController,
    PolicyError,
    compose,
    save_obs_norm,
)
from hdt_service.sim.env import HRCEnv
from hdt_service.sim.state import VECTOR_SIZE


def _folder(tmp_path: Path, cfg: PolicyConfig) -> Path:
    import torch
    from stable_baselines3 import PPO

    torch.manual_seed(0)
    out = tmp_path / f"policy_{cfg.residual}"
    out.mkdir()
    model = PPO("MlpPolicy", PlanningEnv(cfg), n_steps=64, batch_size=64, seed=0, device="cpu")
    model.save(out / "policy.zip")
    save_obs_norm(out / "obs_norm.npz", np.zeros(cfg.obs_size), np.ones(cfg.obs_size), 10.0)
    (out / "card.json").write_text(json.dumps({"config": asdict(cfg)}))
    return out


def test_the_training_env_observes_the_state_and_the_mpc_action_for_a_residual() -> None:
    env = PlanningEnv(PolicyConfig(task="pick_place", residual="mpc", human="none"))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (VECTOR_SIZE + 7,)
    np.testing.assert_allclose(obs[:VECTOR_SIZE], env.env.state.to_vector(), atol=1e-5)
    obs, reward, *_ = env.step(np.zeros(7, dtype=np.float32))
    assert np.isfinite(reward) and obs.shape == (VECTOR_SIZE + 7,)


def test_a_residual_corrects_the_base_step_and_keeps_its_gripper() -> None:
    cfg = PolicyConfig(residual="mpc", residual_scale=0.5)
    base = Action(np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0]), gripper=1.0)
    a = compose(base, np.array([1.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0]), cfg, "hybrid")
    np.testing.assert_allclose(a.delta[:2], [0.7, -0.5])
    assert a.closes  # the base's gripper, not the policy's


def test_the_adaptation_term_costs_every_held_step() -> None:
    from hdt_service.sim.human import StaticHuman, standing_skeleton

    worker = standing_skeleton()
    held = PlanningEnv(PolicyConfig(task="button_press", residual="none", human="static", gamma_adapt=1.0,
                                    curriculum=False))
    held.env.human = StaticHuman(worker)
    free = PlanningEnv(PolicyConfig(task="button_press", residual="none", human="static", gamma_adapt=0.0,
                                    curriculum=False))
    free.env.human = StaticHuman(worker)
    held.reset(seed=0)
    free.reset(seed=0)
    # the worker is lost (stale): the limit holds the robot; only the gamma term differs
    held.env.state = held.env.state.__class__(**{**held.env.state.__dict__, "human_fresh": False})
    free.env.state = free.env.state.__class__(**{**free.env.state.__dict__, "human_fresh": False})
    a = np.full(7, 0.5, dtype=np.float32)
    assert held.step(a)[1] == pytest.approx(free.step(a)[1] - 1.0)


@pytest.mark.parametrize("residual", ["none", "mpc"])
def test_a_policy_folder_is_a_controller(tmp_path, residual) -> None:
    cfg = PolicyConfig(task="button_press", residual=residual, human="none")
    ctrl = PolicyController(_folder(tmp_path, cfg))
    env = HRCEnv("button_press", human="none")
    env.reset(seed=0)
    a = ctrl.act(env.state)
    assert a.delta.shape == (6,) and ctrl.name == ("hybrid" if residual == "mpc" else "ppo")
    assert (ctrl.last_base is None) == (residual == "none")


def test_a_folder_without_its_statistics_is_refused(tmp_path) -> None:
    folder = _folder(tmp_path, PolicyConfig(task="pick_place", residual="none", human="none"))
    (folder / "obs_norm.npz").unlink()
    with pytest.raises(PolicyError, match=r"obs_norm\.npz"):
        PolicyController(folder)


def test_a_policy_of_another_task_is_refused_by_the_factory(tmp_path) -> None:
    folder = _folder(tmp_path, PolicyConfig(task="drawer_open", residual="none", human="none"))
    with pytest.raises(PolicyError, match="drawer_open"):
        make_controller("ppo", "pick_place", policy=folder)


def test_the_switcher_on_a_residual_policy_solves_one_qp_per_decision(tmp_path) -> None:
    folder = _folder(tmp_path, PolicyConfig(task="pick_place", residual="mpc", human="none"))
    sw = make_controller("switcher", "pick_place", hybrid_policy=folder)
    assert sw.far is sw.near.base
    env = HRCEnv("pick_place", human="none")
    env.reset(seed=1)
    calls = []
    solve = sw.far._solve
    sw.far._solve = lambda *a, **k: calls.append(1) or solve(*a, **k)
    sw.reset(1)
    for _ in range(5):
        env.step(sw.act(env.state).to_array())
    assert len(calls) == 5


@pytest.mark.parametrize("residual", ["none", "mpc"])
def test_the_direct_network_call_gives_sb3s_deterministic_action(tmp_path, residual) -> None:
    cfg = PolicyConfig(task="pick_place", residual=residual, human="none")
    ctrl = PolicyController(_folder(tmp_path, cfg))
    assert ctrl._mean_action is not None  # the fast path, not predict
    shipped = Path(__file__).resolve().parents[1] / "models" / "policies" / "pick_place" / "ppo"
    ctrls = [ctrl] + ([PolicyController(shipped)] if residual == "none" and shipped.is_dir() else [])
    rng = np.random.default_rng(0)
    for c in ctrls:
        for _ in range(20):
            obs = rng.normal(0.0, 3.0, c.cfg.obs_size).astype(np.float32)
            expected, _ = c.model.predict(obs, deterministic=True)
            np.testing.assert_allclose(c._deterministic_action(obs), expected, rtol=0, atol=1e-5)
