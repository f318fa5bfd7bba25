"""The gymnasium env: API contract, metrics in info, collisions, PPO and vectorisation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hdt_service.sim  # registers the envs
from hdt_service.eval.episodes import run_episode
from hdt_service.planning.reference import RecklessController, ScriptedController, StandingController
from hdt_service.sim.env import HRCEnv
from hdt_service.sim.state import VECTOR_SIZE, HRCState

INFO_KEYS = {"success", "collision", "overtime", "d_rh", "d_ro", "stage", "steps", "completion_time_s",
             "trajectory_deviation_m", "min_separation_m", "collision_human", "collision_obstacle"}


def _steps(env, controller, seed: int):
    """Yield (reward, terminated, info) per step of one episode of ``controller``."""
    env.reset(seed=seed)
    controller.reset(seed)
    while True:
        _, reward, terminated, truncated, info = env.step(controller.act(env.state).to_array())
        yield reward, terminated, info
        if terminated or truncated:
            return


@pytest.mark.parametrize("env_id", sorted(hdt_service.sim.ENV_IDS))
def test_registered_envs_pass_the_gymnasium_checker(env_id):
    env = gym.make(env_id, human="static")
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_module_qualified_id_works_without_importing_the_package_first():
    env = gym.make("hdt_service.sim:hdt/DrawerOpen-v0", human="none")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (VECTOR_SIZE,)


def test_info_always_carries_the_metrics():
    env = gym.make("hdt/ButtonPress-v0")
    _, info = env.reset(seed=0)
    assert set(info) >= INFO_KEYS
    _, _, _, _, info = env.step(env.action_space.sample())
    assert set(info) >= INFO_KEYS


def test_observation_is_the_paper_state():
    env = HRCEnv("pick_place", human="static")
    obs, info = env.reset(seed=0)
    state = HRCState.from_vector(obs)
    assert np.allclose(state.p_gripper, env.tcp, atol=1e-6)
    assert state.d_gt == pytest.approx(info["d_gt"], abs=1e-6)
    assert state.d_rh == pytest.approx(info["d_rh"], abs=1e-6)
    assert state.stage == info["stage"] and state.human_fresh


def test_observation_is_the_vector_of_the_envs_state():
    env = HRCEnv("drawer_open", human="hmm")
    obs, _ = env.reset(seed=2)
    for _ in range(5):
        assert np.array_equal(obs, env.state.to_vector())
        obs, *_ = env.step(env.action_space.sample())


def test_the_state_says_how_long_the_worker_has_been_tracked():
    env = HRCEnv("drawer_open", human="hmm")
    env.reset(seed=2)
    ages = [env.state.human_tracked_s]
    for _ in range(4):
        env.step(np.zeros(7))
        ages.append(env.state.human_tracked_s)
    assert ages == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    alone = HRCEnv("drawer_open", human="none")
    alone.reset(seed=2)
    assert alone.state.human_tracked_s is None  # no worker: nothing tracked


def test_same_seed_same_episode():
    a, b = HRCEnv("drawer_open"), HRCEnv("drawer_open")
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    act = np.full(7, 0.3, dtype=np.float32)
    for _ in range(20):
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
    assert np.array_equal(oa, ob) and ra == rb


@pytest.mark.parametrize("task", ["drawer_open", "pick_place"])
def test_the_fused_step_is_the_step_of_its_parts(task):
    """One compiled call (command, IK, kinematics, gaps) against _command + _measure, closed loop with a
    worker: the same episode (grasps included: the task sees this step's gripper command), to rounding."""
    fused, parts = HRCEnv(task), HRCEnv(task)
    parts.fused_step = False
    ctrl_f, ctrl_p = ScriptedController(fused.cfg), ScriptedController(parts.cfg)
    steps = list(zip(_steps(fused, ctrl_f, 4), _steps(parts, ctrl_p, 4), strict=True))
    assert steps[-1][0][2]["success"] and steps[-1][1][2]["success"]  # both finish, in the same number of steps
    for (r_f, t_f, i_f), (r_p, t_p, i_p) in steps:
        assert r_f == pytest.approx(r_p, abs=1e-9) and t_f == t_p and i_f["stage"] == i_p["stage"]
        assert i_f.keys() == i_p.keys() and i_f["d_rh"] == pytest.approx(i_p["d_rh"], abs=1e-9)
    assert np.allclose(fused.q, parts.q, atol=1e-9) and np.allclose(fused.state.to_vector(), parts.state.to_vector())
    assert fused.state.human_capsules == pytest.approx(parts.state.human_capsules, abs=1e-9)


@pytest.mark.parametrize("task", ["button_press", "drawer_open", "pick_place"])
def test_every_output_of_the_fused_step_is_that_of_its_parts(task):
    """Observation, reward, flags and every info entry (metrics, measured gaps, reward terms) of the one
    compiled call against the separate calls, over random actions with measurement noise, short episodes
    (truncations) and a worker the random arm runs into (collisions); and env.state where it is read."""
    kinds = {"terminated": 0, "truncated": 0}
    for human in ("hmm", "static"):
        fused, parts = (HRCEnv(task, human=human, noise_sigma_m=0.01, max_steps=60) for _ in range(2))
        parts.fused_step = False
        rng = np.random.default_rng(3)
        for episode in range(4):
            outs = [env.reset(seed=episode) for env in (fused, parts)]
            assert np.array_equal(outs[0][0], outs[1][0]) and outs[0][1] == outs[1][1]
            for i in range(60):
                a = rng.uniform(-1, 1, 7).astype(np.float32)
                if episode % 2:  # towards the worker, down to the bench: contacts
                    a[:3] = (1.0, 0.3 * a[1], -0.3)
                (o_f, r_f, te_f, tu_f, i_f), (o_p, r_p, te_p, tu_p, i_p) = fused.step(a), parts.step(a)
                assert o_f.dtype == o_p.dtype == np.float32 and np.allclose(o_f, o_p, atol=1e-6)
                assert r_f == pytest.approx(r_p, abs=1e-9) and (te_f, tu_f) == (te_p, tu_p)
                assert i_f.keys() == i_p.keys()
                for k, v in i_p.items():
                    assert type(i_f[k]) is type(v), k
                    assert i_f[k] == (v if isinstance(v, (bool, int, str)) else pytest.approx(v, abs=1e-9)), k
                if i % 5 == 0:  # the state built when read (fused: from the packed result)
                    assert np.allclose(fused.state.to_vector(), parts.state.to_vector(), atol=1e-6)
                    assert fused.state.d_rh_true == pytest.approx(parts.state.d_rh_true, abs=1e-9)
                    assert fused.state.d_rh == pytest.approx(parts.state.d_rh, abs=1e-9)  # noise included
                if te_f or tu_f:
                    kinds["terminated" if te_f else "truncated"] += 1
                    break
    assert kinds["terminated"] and kinds["truncated"]  # both ends of an episode were compared


def test_a_task_of_python_code_runs_in_the_env_as_the_compiled_one():
    """A Task subclass with its own update (kind -1) is updated before the compiled step and its status handed
    in: the same episode as the task whose state machine runs inside the step."""
    from hdt_service.sim.tasks import _PICK, PickPlace, TaskStatus, _events_of, _task_points, _task_step

    class PythonPick(PickPlace):
        kind = -1

        def update(self, tcp, closed, board_dy):
            target, place = np.empty(3), np.empty(3)
            mask = _task_step(_PICK, self.state, self.params, np.asarray(tcp, dtype=np.float64), bool(closed),
                              float(board_dy), self._board_y(), target, place)
            return TaskStatus(self.stage, target, place, _events_of(mask))

        def _status(self, events):
            target, place = np.empty(3), np.empty(3)
            _task_points(_PICK, self.state, self.params, target, place)
            return TaskStatus(self.stage, target, place, events)

    compiled, python = HRCEnv("pick_place"), HRCEnv("pick_place")
    python.task = PythonPick(approach_tol_m=python.cfg.approach_tol_m)
    ctrl_c, ctrl_p = ScriptedController(compiled.cfg), ScriptedController(python.cfg)
    steps = list(zip(_steps(compiled, ctrl_c, 4), _steps(python, ctrl_p, 4), strict=True))
    assert steps[-1][0][2]["success"] and steps[-1][1][2]["stage_name"] == "done"
    assert all(a == b for a, b in steps)  # rewards, flags and every info entry
    with pytest.raises(TypeError, match="no compiled state machine"):  # said where the class is written
        type("Bare", (PickPlace,), {"kind": -1})
    from hdt_service.sim.tasks import Task

    with pytest.raises(TypeError, match="abstract"):  # a task of Python code implements update and _status
        type("Half", (Task,), {"_status": lambda self, events: None})()


def test_joint_angles_of_the_wrong_shape_are_refused_by_the_compiled_step():
    env = HRCEnv("pick_place")
    env.reset(seed=0)
    env.step(np.zeros(7, dtype=np.float32))
    env.q = np.zeros(5)  # set from outside (a what-if): the compiled step must not read past it
    with pytest.raises(ValueError, match="wrong shape"):
        env.step(np.full(7, 0.1, dtype=np.float32))


@pytest.mark.parametrize("task", ["button_press", "drawer_open", "pick_place"])
def test_scripted_policy_succeeds_without_a_worker(task):
    env = HRCEnv(task, human="none")
    results = [run_episode(env, ScriptedController(env.cfg), seed) for seed in range(5)]
    assert all(r.success and not r.collision for r in results)
    assert all(np.isfinite(r.completion_time_s) for r in results)


def test_reckless_policy_drives_into_a_worker_standing_at_the_bench():
    env = HRCEnv("pick_place", human="static")
    results = [run_episode(env, RecklessController(env.cfg), seed) for seed in range(5)]
    assert all(r.collision and r.collision_human for r in results)
    assert all(r.min_separation_m <= 0 for r in results)


def test_standing_robot_is_never_hit_by_a_worker_who_does_not_touch_it():
    env = HRCEnv("button_press", human="static", max_steps=200)
    results = [run_episode(env, StandingController(), seed) for seed in range(10)]
    assert not any(r.collision for r in results)
    assert all(r.overtime and r.steps == 200 for r in results)


def test_collision_terminates_with_the_penalty():
    env = HRCEnv("pick_place", human="static")
    *_, (_, terminated, info) = _steps(env, RecklessController(env.cfg), seed=0)
    assert terminated and info["collision"]
    assert info["r_stage"] == pytest.approx(env.cfg.reward.collide)


def test_stage_bonuses_are_paid_once():
    env = HRCEnv("button_press", human="none")
    bonuses = [info["r_stage"] for _, _, info in _steps(env, ScriptedController(env.cfg), seed=1)]
    rc = env.cfg.reward
    # two stages may complete in one step (a 2 cm step presses the 12 mm button through)
    assert sum(bonuses) == pytest.approx(rc.approach + rc.manipulate + rc.execute)


def test_noise_changes_measured_not_true_distances():
    clean, noisy = HRCEnv("pick_place", human="static"), HRCEnv("pick_place", human="static", noise_sigma_m=0.02)
    _, ic = clean.reset(seed=3)
    _, inoisy = noisy.reset(seed=3)
    assert ic["d_rh"] == pytest.approx(inoisy["d_rh"])
    assert inoisy["d_rh_measured"] != pytest.approx(inoisy["d_rh"], abs=1e-9)


def test_unknown_task_or_worker_is_rejected_by_name():
    with pytest.raises(ValueError, match="cooking"):
        HRCEnv("cooking")
    with pytest.raises(ValueError, match="robot"):
        HRCEnv("pick_place", human="robot")


def test_vectorised_envs_step_together():
    envs = gym.make_vec("hdt/PickPlace-v0", num_envs=3, vectorization_mode="sync", human="static")
    obs, infos = envs.reset(seed=0)
    assert obs.shape == (3, VECTOR_SIZE)
    obs, rewards, _term, _trunc, infos = envs.step(envs.action_space.sample())
    assert rewards.shape == (3,) and "d_rh" in infos
    envs.close()


def test_stock_ppo_trains_a_few_hundred_steps(tmp_path):
    torch = pytest.importorskip("torch")
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(1)
    venv = make_vec_env("hdt/DrawerOpen-v0", n_envs=2, seed=0, env_kwargs={"human": "hmm"})
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))  # SB3's default logger leaves a folder in /tmp
    model.learn(total_timesteps=512)
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (2, 7)
    venv.close()


def test_physics_mode_servos_follow_the_ik_and_the_task_still_succeeds():
    from hdt_service.sim.env import EnvConfig

    env = HRCEnv("pick_place", human="none", config=EnvConfig(physics=True))
    result = run_episode(env, ScriptedController(env.cfg), seed=1)
    assert result.success and not result.collision
    assert np.allclose(env.q, env._scene.arm_q)  # the state is the simulated arm's measured joints
    env.close()


def test_the_worker_can_stand_further_from_the_robot():
    near, far = HRCEnv("pick_place", human="static"), HRCEnv("pick_place", human="static", stand_x_m=0.9)
    _, i_near = near.reset(seed=0)
    _, i_far = far.reset(seed=0)
    assert far.skeleton[0, 0] == pytest.approx(0.9)
    assert i_far["d_rh"] > i_near["d_rh"] + 0.2


def test_a_standing_robot_clear_of_everything_earns_no_proximity_penalty():
    env = HRCEnv("button_press", human="static")
    env.reset(seed=0)
    for _ in range(20):
        *_, info = env.step(StandingController().act(env.state).to_array())
        assert info["r_obstacle"] == 0.0 and info["d_ro"] > env.cfg.reward.d_safety_m


def test_the_arm_mounting_is_not_an_obstacle():
    from hdt_service.sim.robot import load_ur3

    ur3 = load_ur3()
    links = {ur3.capsules[k].link for k in ur3.plane_capsules}
    assert "base_link" not in links and "shoulder_link" not in links
    assert {"forearm_link", "wrist_3_link"} <= links


@pytest.mark.parametrize(
    ("action", "message"),
    [(np.full(7, np.nan, np.float32), "finite"), (np.zeros(6, np.float32), r"shape \(7,\)")],
)
def test_bad_actions_are_refused_with_a_clear_error(action, message) -> None:
    env = gym.make("hdt/ButtonPress-v0", human="none")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.unwrapped.step(action)
    env.close()
