"""The oracle sequencer of benchmarks/oracle_steps.py (which cube OGBench's oracle is handed next), and
benchmarks/landmarks_result.py's pooling of a layer's evaluations."""

from __future__ import annotations

import numpy as np

from benchmarks.oracle_steps import next_move

TABLE = np.array([[x, y, 0.02] for x in np.linspace(0.3, 0.55, 6) for y in np.linspace(-0.3, 0.3, 13)])


def test_a_stack_is_built_from_its_base_up():
    pos = np.array([[0.425, -0.2, 0.02], [0.425, 0.2, 0.02]])
    goals = np.array([[0.425, 0.0, 0.06], [0.425, 0.0, 0.02]])  # cube 0 on top of cube 1
    cube, target = next_move(pos, goals, TABLE)
    assert cube == 1 and np.allclose(target, goals[1])
    pos[1] = goals[1]
    cube, target = next_move(pos, goals, TABLE)
    assert cube == 0 and np.allclose(target, goals[0])
    pos[0] = goals[0]
    assert next_move(pos, goals, TABLE) is None


def test_a_swap_first_moves_one_cube_out_of_the_way():
    pos = np.array([[0.425, -0.1, 0.02], [0.425, 0.1, 0.02]])
    goals = pos[::-1].copy()
    cube, target = next_move(pos, goals, TABLE)
    others = np.concatenate([np.delete(pos, cube, 0), goals])
    assert np.min(np.linalg.norm(others[:, :2] - target[:2], axis=1)) > 0.1  # a free spot, not a goal
    pos[cube] = target
    follow, goal = next_move(pos, goals, TABLE)
    assert follow != cube and np.allclose(goal, goals[follow])  # the other cube's goal is free now


def test_a_layer_result_pools_its_evaluations_and_reads_the_training_time_from_the_log():
    from benchmarks.landmarks_result import pooled, training_wall_s

    a = {"n_episodes_per_task": 50, "success_per_task": {"1": 100.0, "2": 60.0}}
    b = {"n_episodes_per_task": 50, "success_per_task": {"1": 90.0, "2": 40.0}}
    assert pooled([a, b]) == {"episodes_per_task": 100, "per_task": {"1": 95.0, "2": 50.0}, "overall": 72.5}
    log = (
        "Training: 2%|x| 200/1200 [00:10]INFO 2026-12-24 06:00:00 ot_train.py:641 step:200 smpl:2K\n"
        "INFO 2026-12-24 06:01:00 ot_train.py:641 step:400 smpl:3K\n"
        "Training: 99%INFO 2026-12-24 06:05:00 ot_train.py:641 step:1K smpl:9K\n"
    )
    assert training_wall_s(log, steps=1200) == 300 * 1200 / 1000  # 1 000 steps in 5 min, scaled to 1 200
