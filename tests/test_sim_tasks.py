"""Task state machines, the moving board and the episode metrics."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.sim.tasks import (
    BOARD_HALF_TRACK_M,
    Board,
    ButtonPress,
    DrawerOpen,
    EpisodeMetrics,
    PickPlace,
    TaskStatus,
)


def _still_board() -> Board:
    b = Board()
    b.reset(np.random.default_rng(0))
    b.velocity = 0.0
    return b


def test_board_moves_at_5_to_10_cm_per_second_and_stays_on_its_track():
    rng = np.random.default_rng(0)
    for _ in range(20):
        board = Board()
        board.reset(rng)
        assert 0.05 <= abs(board.velocity) <= 0.10
        ys = []
        for _ in range(200):
            dy = board.step(0.1)
            assert abs(dy) <= abs(board.velocity) * 0.1 + 1e-12
            ys.append(board.y)
        assert max(abs(y) for y in ys) <= BOARD_HALF_TRACK_M + 1e-12


def test_button_press_goes_through_every_stage():
    board, task = _still_board(), ButtonPress()
    st = task.reset(np.random.default_rng(0), board)
    cap = st.target
    assert task.update(cap + [0, 0, 0.05], False, 0.0).stage == 0
    st = task.update(cap, False, 0.0)
    assert st.stage == 1 and st.events == ["approach"]
    st = task.update(cap - [0, 0, 0.006], False, 0.0)
    assert st.stage == 2 and st.events == ["manipulate"]
    st = task.update(cap - [0, 0, 0.012], False, 0.0)
    assert st.success and st.events == ["execute"]


def test_button_springs_back_when_the_gripper_leaves():
    board, task = _still_board(), ButtonPress()
    cap = task.reset(np.random.default_rng(0), board).target
    task.update(cap - [0, 0, 0.006], False, 0.0)
    assert task.depression > 0
    task.update(cap + [0.1, 0, 0], False, 0.0)
    assert task.depression == 0.0


def test_drawer_opens_only_while_the_handle_is_held():
    board, task = _still_board(), DrawerOpen()
    handle = task.reset(np.random.default_rng(0), board).target
    task.update(handle, False, 0.0)
    pulled = task.update(handle - [0.05, 0, 0], False, 0.0)  # not grasped: the drawer does not follow
    assert task.opening == 0.0 and not pulled.success
    task.update(handle, False, 0.0)
    st = task.update(handle, True, 0.0)
    assert st.stage == 2 and task.grasped
    task.update(handle - [0.05, 0, 0], True, 0.0)
    assert task.opening == pytest.approx(0.05)
    st = task.update(handle - [0.10, 0, 0], True, 0.0)
    assert st.success


def test_pick_place_succeeds_when_released_over_the_placing_area():
    board, task = _still_board(), PickPlace()
    st = task.reset(np.random.default_rng(0), board)
    obj, place = st.target, st.place
    task.update(obj, False, 0.0)
    st = task.update(obj, True, 0.0)
    assert st.stage == 2 and task.held
    task.update(place, True, 0.0)
    st = task.update(place, False, 0.0)
    assert st.success and np.allclose(task.obj, place)


def test_pick_place_drop_elsewhere_restarts_the_task():
    board, task = _still_board(), PickPlace()
    obj = task.reset(np.random.default_rng(0), board).target
    task.update(obj, False, 0.0)
    task.update(obj, True, 0.0)
    st = task.update(np.array([0.1, 0.2, 0.2]), False, 0.0)
    assert st.stage == 0 and not task.held
    assert task.obj[2] == pytest.approx(task.cube_half_m)  # fell onto the bench


def test_objects_ride_the_board():
    board, task = _still_board(), PickPlace()
    y0 = task.reset(np.random.default_rng(0), board).target[1]
    st = task.update(np.array([0.0, 0.0, 0.3]), False, 0.01)
    assert st.target[1] == pytest.approx(y0 + 0.01)


def test_metrics_count_collisions_separation_and_completion():
    m = EpisodeMetrics()
    target = np.array([1.0, 0.0, 0.0])
    m.update(np.zeros(3), TaskStatus(0, target, target), 0.30, 0.20, 0.1)
    m.update(np.array([0.0, 0.1, 0.0]), TaskStatus(0, target, target), 0.10, 0.25, 0.1)
    assert m.min_separation_m == pytest.approx(0.10) and not m.collision
    assert m.trajectory_deviation_m == pytest.approx(0.05)  # 0 then 0.1 off the straight path
    m.update(np.zeros(3), TaskStatus(3, target, target), -0.01, 0.25, 0.1)
    assert m.collision and m.collision_human and not m.collision_obstacle
    assert m.success and m.completion_time_s == pytest.approx(0.3) and m.steps == 3


def test_metrics_read_as_their_types_and_compare_by_value():
    m = EpisodeMetrics()
    info = m.as_info()
    assert list(info) == ["success", "collision", "collision_human", "collision_obstacle", "contact_while_stopped",
                          "overtime", "steps", "completion_time_s", "trajectory_deviation_m", "min_separation_m",
                          "min_d_rh", "min_d_ro"]
    assert info["steps"] == 0 and info["min_separation_m"] == float("inf") and info["success"] is False
    target = np.array([1.0, 0.0, 0.0])
    m.update(np.zeros(3), TaskStatus(1, target, target), 0.0, 0.3, 0.1, moving=False)  # touched while standing
    m.overtime = True
    assert m.contact_while_stopped is True and m.collision is False and m.overtime is True
    assert type(m.steps) is int and type(m.min_d_rh) is float and m.steps == 1
    m.update(np.ones(3), TaskStatus(3, target, target), 0.2, -0.1, 0.1)  # a collision, and done
    for k, v in m.as_info().items():  # the info's literal and the fields read the same entries
        assert getattr(m, k) == v and type(getattr(m, k)) is type(v), k
    other = EpisodeMetrics()
    assert other != m and other == EpisodeMetrics() and "contact_while_stopped=True" in repr(m)
    with pytest.raises(AttributeError):
        m.not_a_metric = 1  # a typo is an error, not a silent new field


def test_compiled_distances_equal_the_numpy_expressions_bit_for_bit():
    import math

    from hdt_service.sim.tasks import _dist, _point_segment, point_segment_distance

    rng = np.random.default_rng(5)
    for _ in range(500):
        p, a, b = rng.normal(0.0, 0.3, (3, 3))
        d = p - a
        assert _dist(p, a) == math.sqrt(d @ d)
        ab = b - a
        t = min(max(float((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0), 1.0)
        e = p - (a + t * ab)
        assert _point_segment(p, a, b) == point_segment_distance(p, a, b) == math.sqrt(e @ e)


def test_a_reset_compiles_the_state_machine_so_no_update_does() -> None:
    """A service resets its task before it declares itself up; its loop's first update must not compile
    (~5 s on an empty numba cache). In a fresh process: no signature before the reset, one after it, the
    same one the update uses."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from hdt_service.sim.tasks import TASKS, Board, _task_step\n"
        "assert not _task_step.signatures\n"
        "for task in TASKS.values():\n"
        "    b = Board(); b.reset(np.random.default_rng(0)); t = task(); t.reset(np.random.default_rng(0), b)\n"
        "n = len(_task_step.signatures)\n"
        "assert n == 1, _task_step.signatures\n"
        "t.update(np.array([0.3, 0.0, 0.1]), True, 0.001)\n"
        "assert len(_task_step.signatures) == n, _task_step.signatures\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
