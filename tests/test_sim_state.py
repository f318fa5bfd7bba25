"""The one HRC state and the one separation function: the env, the simulation twin and a script agree."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hdt_service.sim.env import HRCEnv
from hdt_service.sim.human import standing_skeleton
from hdt_service.sim.robot import load_ur3
from hdt_service.sim.state import (
    VECTOR_SIZE,
    HRCState,
    Obstacles,
    StateError,
    cell_obstacles,
    measure_separations,
    observe,
)

# a configuration with the arm reaching towards the worker, and the worker leaning in
Q = np.array([0.35, -1.4, 1.5, -1.6, -1.57, 0.2])


def _worker() -> np.ndarray:
    skel = standing_skeleton()
    skel[13] += [-0.25, 0.05, 0.25]  # left wrist reaching over the bench
    skel[12] += [-0.12, 0.02, 0.10]
    return skel


@pytest.fixture(scope="module")
def ur3():
    return load_ur3()


def test_state_vector_round_trips_every_named_field() -> None:
    st = HRCState(np.array([0.1, 0.2, 0.3]), np.array([0.3, 0.0, 0.04]), np.array([0.5, 0.0, 0.2]),
                  np.array([0.16, -0.3, 0.02]), d_ro=0.2, d_rh=0.4, d_gt=0.3, d_gp=0.6, stage=2,
                  gripper_closed=True, human_fresh=False)
    v = st.to_vector()
    assert v.shape == (VECTOR_SIZE,) and v.dtype == np.float32
    back = HRCState.from_vector(v)
    assert back.stage == 2 and back.gripper_closed and not back.human_fresh and back.stage_name == "execute"
    for name in ("p_gripper", "p_target", "p_hazard", "p_place"):
        np.testing.assert_allclose(getattr(back, name), getattr(st, name), atol=1e-7)
    assert (back.d_ro, back.d_rh, back.d_gt, back.d_gp) == pytest.approx((0.2, 0.4, 0.3, 0.6))


@pytest.mark.parametrize(("vector", "message"), [
    (np.zeros(16), r"shape \(19,\)"),
    (np.full(VECTOR_SIZE, np.nan), "non-finite"),
    (np.r_[np.zeros(16), 7.0, 0.0, 1.0], "stage"),
])
def test_bad_state_vectors_are_refused_with_the_reason(vector, message) -> None:
    with pytest.raises(StateError, match=message):
        HRCState.from_vector(vector)


def test_without_a_worker_d_rh_is_infinite_and_the_hazard_is_the_obstacle(ur3) -> None:
    sep = measure_separations(ur3, ur3.home_q, [], cell_obstacles())
    assert sep.d_rh == np.inf and sep.p_human is None and sep.human_index == -1
    np.testing.assert_array_equal(sep.hazard_point, sep.p_obstacle)
    assert 0 < sep.d_ro <= sep.d_obstacle  # the bench plane can only make d_ro smaller


def test_the_nearest_of_several_workers_is_reported(ur3) -> None:
    far = standing_skeleton() + [1.0, 0.0, 0.0]
    near = _worker()
    one = measure_separations(ur3, Q, [near], cell_obstacles())
    both = measure_separations(ur3, Q, [far, near], cell_obstacles())
    assert both.human_index == 1 and both.d_rh == pytest.approx(one.d_rh)
    np.testing.assert_allclose(both.p_human, one.p_human)


def test_a_plane_far_below_leaves_only_the_capsule_obstacles(ur3) -> None:
    pillar = cell_obstacles()
    no_bench = Obstacles(pillar.segments, pillar.radii, plane_z=-10.0)
    sep = measure_separations(ur3, Q, [], no_bench)
    assert sep.d_ro == pytest.approx(sep.d_obstacle)


def test_observe_caps_the_measured_gaps_but_keeps_the_true_ones(ur3) -> None:
    sep = measure_separations(ur3, ur3.home_q, [], cell_obstacles())
    st = observe(sep, np.zeros(3), np.ones(3), 0, False, cap_m=2.0)
    assert st.d_rh == 2.0 and st.d_rh_true == np.inf
    assert st.d_gt == pytest.approx(np.linalg.norm(sep.tcp))


_SCRIPT = """
import json, sys
import numpy as np
from hdt_service.sim.robot import load_ur3
from hdt_service.sim.state import cell_obstacles, measure_separations
q, skel = json.loads(sys.stdin.read())
sep = measure_separations(load_ur3(), np.array(q), [np.array(skel)], cell_obstacles())
print(json.dumps([sep.d_rh, sep.d_ro, sep.p_human.tolist()]))
"""


def test_env_simulation_twin_and_a_script_measure_the_same_separations(ur3) -> None:
    from hdt_service.services.simtwin import SimTwin
    from hdt_service.twin.bus import Bus
    from hdt_service.twin.testing import free_tcp_port, hub_settings

    skel = _worker()
    env = HRCEnv("pick_place", human="static")
    env.reset(seed=0)
    env.q, env.skeleton = Q.copy(), skel
    env._measure()

    with Bus(hub_settings(free_tcp_port()), service="simtwin", hub=True) as bus:
        twin = SimTwin(bus.settings, bus)
        try:
            twin.executor.q = Q.copy()
            twin._measure(skel)
            tw = twin.separations
        finally:
            twin.close()

    out = subprocess.run([sys.executable, "-c", _SCRIPT], input=json.dumps([Q.tolist(), skel.tolist()]),
                         capture_output=True, text=True, check=True, timeout=120)
    d_rh, d_ro, p_human = json.loads(out.stdout)

    assert env.d_rh == tw.d_rh == pytest.approx(d_rh, abs=1e-12)
    assert env.d_ro == tw.d_ro == pytest.approx(d_ro, abs=1e-12)
    assert 0 < env.d_rh < 0.5  # the scene is a meaningful one: the worker is near the arm
    np.testing.assert_allclose(env.state.p_hazard, p_human, atol=1e-12)


def test_capsule_speeds_bound_every_point_of_each_capsule() -> None:
    """A worker turning about the pelvis: every sampled point of every capsule moves no faster than its bound."""
    from hdt_service.sim.human import capsule_speeds, skeleton_capsules, standing_skeleton

    a = standing_skeleton()
    a[13] += [0.25, 0.1, 0.3]  # the left hand raised and forward: a bent arm
    a[16] += [0.3, -0.1, 0.25]
    c, s = np.cos(0.05), np.sin(0.05)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    b = (a - a[0]) @ Rz.T + a[0] + [0.01, 0.0, 0.0]
    b[16] += [0.0, 0.02, 0.01]  # and the right wrist moves on its own
    dt = 0.1
    bound = capsule_speeds(a, b, dt)
    ca, cb = skeleton_capsules(a), skeleton_capsules(b)
    for k in range(len(ca)):
        for t in np.linspace(0.0, 1.0, 11):
            pa = ca[k, 0] + t * (ca[k, 1] - ca[k, 0])
            pb = cb[k, 0] + t * (cb[k, 1] - cb[k, 0])
            assert np.linalg.norm(pb - pa) / dt <= bound[k] + 1e-9
        assert bound[k] == pytest.approx(max(np.linalg.norm(cb[k, e] - ca[k, e]) for e in range(2)) / dt)
