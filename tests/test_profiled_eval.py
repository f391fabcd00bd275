"""benchmarks.profiled_eval: each episode's steps to success and the time split, read around LeRobot's
rollout."""

from __future__ import annotations

import time

import pytest
import torch

from benchmarks.profiled_eval import EpisodeRecorder, summarise


class _FakeVectorEnv:
    def __init__(self, task_id: int, n: int):
        self.task_id, self.n, self.stepped = task_id, n, 0

    def get_attr(self, name):
        assert name == "task_id"
        return (self.task_id,) * self.n

    def step(self, action):
        time.sleep(0.002)
        self.stepped += 1


class _FakePolicy:
    def select_action(self, observation):
        time.sleep(0.003)
        return observation


def _fake_rollout(success_steps: list[int | None], n_steps: int):
    """A rollout whose env i first succeeds at 1-based step success_steps[i] (None: runs out of time)."""

    def rollout(
        env,
        policy,
        preprocessor,
        postprocessor,
        env_preprocessor,
        env_postprocessor,
        seeds=None,
        render_callback=None,
    ):
        for _ in range(n_steps):
            env_postprocessor(postprocessor(policy.select_action(env_preprocessor(preprocessor(0)))))
            env.step(None)
            if render_callback is not None:
                render_callback(env)
        success = torch.zeros(len(success_steps), n_steps, dtype=torch.bool)
        done = torch.zeros_like(success)
        for i, k in enumerate(success_steps):
            if k is not None:
                success[i, k - 1] = True
                done[i, k - 1 :] = True
        done[:, -1] = True  # the time limit
        return {"success": success, "done": done}

    return rollout


def _call(recorder, rollout, env, policy, seeds):
    ident = lambda x: x  # noqa: E731
    return recorder.wrap(rollout)(
        env=env,
        policy=policy,
        preprocessor=ident,
        postprocessor=ident,
        env_preprocessor=ident,
        env_postprocessor=ident,
        seeds=seeds,
        render_callback=lambda e: time.sleep(0.001),
    )


def test_recorder_reads_steps_to_success_and_times_policy_and_env():
    recorder, policy = EpisodeRecorder(), _FakePolicy()
    env = _FakeVectorEnv(task_id=3, n=3)
    _call(recorder, _fake_rollout([5, None, 2], n_steps=6), env, policy, seeds=[1000, 1001, 1002])
    assert [
        (e["task_id"], e["seed"], e["success"], e["steps_to_success"], e["steps"]) for e in recorder.episodes
    ] == [
        (3, 1000, True, 5, 5),
        (3, 1001, False, None, 6),
        (3, 1002, True, 2, 2),
    ]
    assert env.stepped == 6 and recorder.env_steps == 18
    s = recorder.seconds
    assert s["select_action"] >= 6 * 0.003 and s["env_step"] >= 6 * 0.002 and s["render"] >= 6 * 0.001
    assert s["rollout"] >= s["select_action"] + s["env_step"] + s["render"]
    # the timers are the instance's only while the rollout runs
    assert "select_action" not in vars(policy) and "step" not in vars(env)


def test_summary_keeps_lerobots_episodes_per_task_and_takes_medians():
    recorder = EpisodeRecorder()
    # task 1: a batch of 3 for 2 episodes (LeRobot drops the third); task 2: none succeeds
    _call(recorder, _fake_rollout([10, 20, 1], n_steps=30), _FakeVectorEnv(1, 3), _FakePolicy(), [0, 1, 2])
    _call(recorder, _fake_rollout([None, None, None], n_steps=30), _FakeVectorEnv(2, 3), _FakePolicy(), None)
    summary = summarise(recorder, n_episodes=2, eval_s=30.0)
    assert summary["median_steps_to_success_per_task"] == {"1": 15.0, "2": None}
    assert summary["median_steps_to_success"] == 15.0
    assert summary["success_per_task"] == {"1": 100.0, "2": 0.0}
    assert summary["episodes_per_min"] == pytest.approx(8.0)  # 4 kept episodes in 30 s
    assert summary["seconds"]["other"] == pytest.approx(
        summary["seconds"]["rollout"]
        - sum(summary["seconds"][k] for k in ("select_action", "env_step", "processors", "render"))
    )
