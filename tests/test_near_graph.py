"""The far-goal layer (policies/near_graph): the graph's shortest paths on data whose answer is known, a
subgoal chain that reaches a goal no single window holds, save -> load -> plan from the checkpoint alone, and
the errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import TINY_TRAIN_FLAGS, tiny_near_settings

from lerobot_near.core.atomic import OutputExistsError
from lerobot_near.core.errors import CheckpointError, ConfigError
from lerobot_near.policies.near_graph.configuration_near_graph import NEaRGraphConfig
from lerobot_near.policies.near_graph.graph import GOAL, GoalGraph
from lerobot_near.tools.build_graph import BuildGraphConfig, build_graph_checkpoint

BIN = Path(sys.executable).parent


def _episodes(*runs: list[tuple[float, int]]) -> tuple[np.ndarray, np.ndarray]:
    """1-D object episodes as runs of (value, frames spent there) -> frame values (F, 1), episode starts."""
    values, starts, at = [], [], 0
    for episode in runs:
        frames = [v for v, n in episode for _ in range(n)]
        values += frames
        starts += [at] * len(frames)
        at += len(frames)
    return np.asarray(values, dtype=np.float32)[:, None], np.asarray(starts)


# 0 -> 1 -> 2 -> 3 (10 steps each), 3 -> 4 -> 5, a slow 1 -> 2 (20 steps: the edge's mean is 15), and a direct
# but slower 0 -> 5 (100 steps). Shortest 0 -> 5: 10 + 15 + 10 + 10 + 10 = 55 through 1, 2, 3, 4.
KNOWN = _episodes(
    [(0, 10), (1, 10), (2, 10), (3, 10)],
    [(3, 10), (4, 10), (5, 5)],
    [(1, 20), (2, 1)],
    [(0, 100), (5.1, 1)],  # 5.1 falls in 5's cell (cell 0.5): one node
)


@pytest.fixture(scope="module")
def known_graph() -> GoalGraph:
    values, starts = KNOWN
    return GoalGraph.build(values, starts, cell=np.array([0.5]), origin=np.array([0.0]))


def test_graph_nodes_edges_and_mean_steps_follow_the_data(known_graph):
    g = known_graph
    assert g.cells[:, 0].tolist() == [0, 2, 4, 6, 8, 10]  # six configurations, grid aligned on 0
    edges = {(int(a), int(b)): float(s) for (a, b), s in zip(g.edges, g.steps, strict=True)}
    assert edges == {(0, 1): 10, (1, 2): 15, (2, 3): 10, (3, 4): 10, (4, 5): 10, (0, 5): 100}
    # each node's frame is a real one, the nearest to the node's mean: 5's frames are 5 (x5) and 5.1
    assert g.node_goals[:, 0].tolist() == pytest.approx([0, 1, 2, 3, 4, 5])
    # frames per visit: 0 (10, 100), 1 (10, 20), 2 (10, 1), 3 (10, 10), 4 (10), 5 (5, 1)
    assert g.dwell.tolist() == pytest.approx([55, 15, 5.5, 10, 10, 3])


def test_dijkstra_cost_to_go_and_subgoals_along_the_shortest_path(known_graph):
    g = known_graph
    cost, _ = g.to_goal(5)
    assert cost.tolist() == [55, 45, 30, 20, 10, 0]
    assert g.subgoal(0, 5, reach=25) == (2, 55)  # 0 -> 1 (10) -> 2 (25); 3 would be 35 away
    assert g.subgoal(0, 5, reach=5) == (1, 55)  # the first hop is longer than the reach: still the next node
    assert g.subgoal(0, 5, reach=60) == (GOAL, 55)  # the goal is within reach: plan toward it directly
    assert g.subgoal(5, 0, reach=25)[0] == GOAL  # no path back to 0 in the data: NEaR gets the goal as it is
    # only configurations the data rests in: 2 (5.5 frames a visit) is passed by, 1 is the last such in reach
    assert g.subgoal(0, 5, reach=25, min_dwell=8) == (1, 55)
    # none rests long enough before the goal: the goal
    assert g.subgoal(1, 5, reach=5, min_dwell=12) == (GOAL, 45)
    # snapping: a value in a known cell, and one in an unseen cell (nearest node, in cells)
    assert g.node_of(np.array([[2.2], [7.0]], dtype=np.float32)).tolist() == [2, 5]


def test_graph_survives_its_tensors(known_graph):
    kept = known_graph.tensors()
    assert "cells" not in kept  # each node's cell is its frame's: derived again, not stored
    again = GoalGraph.from_tensors(kept)
    assert np.array_equal(again.cells, known_graph.cells)
    assert again.subgoal(0, 5, reach=25) == (2, 55)
    assert np.array_equal(again.edges, known_graph.edges)


def _graph_config(**kw) -> NEaRGraphConfig:
    return NEaRGraphConfig(**tiny_near_settings(), goal_groups=["objects"], **kw)


@pytest.fixture(scope="module")
def graph_policy(tiny_dataset):
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    ds, _ = tiny_dataset
    cfg = _graph_config(graph_reach_steps=6.0, graph_min_dwell=0.0)  # the synthetic cubes never rest
    policy = make_policy(cfg, ds_meta=ds.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    return policy.eval(), pre, post


def test_lerobot_builds_the_graph_from_the_training_dataset(graph_policy):
    policy, _, _ = graph_policy
    cfg = policy.config
    assert cfg.type == "near_graph" and cfg.goal_dims == [19, 20, 21]  # cube-single's cube position
    assert cfg.graph_cell_sizes == [0.4, 0.4, 0.4]  # OGBench's success radius of a cube, in observation units
    built = cfg.graph_built
    assert (
        built.num_nodes == len(policy.graph_node_goals) > 1 and built.num_edges == len(policy.graph_edges) > 1
    )
    assert built.cell_radii == cfg.graph_cell_radii and built.cell_sizes == cfg.graph_cell_sizes
    # every training frame snaps to its own cell's node
    frames = policy.memory.states[:, cfg.goal_dims].numpy()
    nodes = policy.graph.node_of(frames)
    cells = np.rint((frames - policy.graph.origin) / policy.graph.cell).astype(np.int64)
    assert np.array_equal(policy.graph.cells[nodes], cells)


def _far_goal(policy) -> tuple[torch.Tensor, torch.Tensor, int, float]:
    """The first frame, a goal the data reaches from it only far beyond the reach (the farthest node it
    reaches, a real frame's objects), that node and its cost-to-go from the first frame."""
    graph, dims = policy.graph, policy.config.goal_dims
    state = policy.memory.states[:1].clone()
    start = int(graph.node_of(state[:, dims].numpy())[0])
    costs = np.array([graph.to_goal(n)[0][start] for n in range(graph.num_nodes)])
    goal_node = int(np.where(np.isfinite(costs), costs, -1).argmax())
    goal = state.clone()
    goal[:, dims] = torch.as_tensor(graph.node_goals[goal_node])
    return state, goal, goal_node, float(costs[goal_node])


def test_a_subgoal_chain_reaches_a_goal_that_no_window_holds(graph_policy):
    """A controller that reaches whatever the layer hands it within the reach gets to a goal far beyond it."""
    policy, _, _ = graph_policy
    graph, dims, reach = policy.graph, policy.config.goal_dims, policy.config.graph_reach_steps
    state, goal, goal_node, cost = _far_goal(policy)  # a goal many windows away
    assert cost > 3 * reach
    hops = []
    for _ in range(200):
        target, info = policy.planning_goal(state, goal)
        sub = int(info["subgoal_node"][0])
        if sub == GOAL:
            break
        here = int(info["node"][0])
        cost_to_go = graph.to_goal(goal_node)[0]
        assert cost_to_go[sub] < cost_to_go[here]  # always closer to the goal
        # a real frame's objects
        assert torch.equal(target[:, dims], torch.as_tensor(graph.node_goals[sub])[None])
        hops.append(sub)
        state[:, dims] = target[:, dims]  # the controller reaches its subgoal
    assert sub == GOAL and len(hops) >= 3  # several subgoals, then the goal itself is within reach
    target, _ = policy.planning_goal(state, goal)
    assert torch.equal(target, goal)


def test_save_load_plans_from_the_checkpoint_alone(graph_policy, tmp_path):
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    policy, pre, post = graph_policy
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    loaded = get_policy_class("near_graph").from_pretrained(tmp_path).eval()  # no dataset at hand
    assert loaded.memory is None
    for key in ("node_goals", "dwell", "edges", "steps", "cell", "origin"):
        assert torch.equal(getattr(loaded, f"graph_{key}"), getattr(policy, f"graph_{key}"))
    assert np.array_equal(loaded.graph.cells, policy.graph.cells)
    pre2, post2 = make_pre_post_processors(loaded.config, pretrained_path=str(tmp_path))
    state = policy.memory.states[:2].clone()
    raw = {"observation.state": torch.randn(2, 28), "observation.goal": torch.randn(2, 28)}
    actions = []
    for p, pr, po in ((policy, pre, post), (loaded, pre2, post2)):
        p.reset()
        torch.manual_seed(3)
        with torch.inference_mode():
            actions.append(torch.stack([po(p.select_action(pr(dict(raw)))) for _ in range(3)]))
        assert {"node", "goal_node", "subgoal_node", "cost_to_go"} <= set(p.plan_log[0])
    assert torch.equal(actions[0], actions[1])
    assert (
        loaded.planning_goal(state, state.flip(0))[1]["subgoal_node"].tolist()
        == policy.planning_goal(state, state.flip(0))[1]["subgoal_node"].tolist()
    )


def test_near_graph_meets_lerobots_policy_contract_from_its_defaults(tmp_path):
    """LeRobot's own policy checks (test_policy_defaults, test_save_and_load_pretrained, test_policy), for
    near_graph: its defaults construct with the features alone, save and load; without a graph it refuses to
    plan, naming the build; made on an OGBench dataset it reads its graph off it, trains a step and acts."""
    from helpers import write_dataset
    from lerobot.configs import PreTrainedConfig
    from lerobot.configs.types import FeatureType
    from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_near.core.constants import OBS_GOAL

    ds, _ = write_dataset(tmp_path / "data", n_episodes=2, length=140, seed=1, repo_id="local/contract")
    config_cls, policy_cls = PreTrainedConfig.get_choice_class("near_graph"), get_policy_class("near_graph")
    cfg = config_cls()
    assert cfg.goal_groups == ["objects"] and cfg.graph_built is None
    features = dataset_to_policy_features(ds.meta.features)
    cfg.output_features = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    cfg.input_features = {k: f for k, f in features.items() if k not in cfg.output_features}
    bare = policy_cls(cfg)
    bare.save_pretrained(tmp_path / "bare")
    loaded = policy_cls.from_pretrained(tmp_path / "bare", config=cfg)
    assert all(torch.equal(v, loaded.state_dict()[k]) for k, v in bare.state_dict().items())
    with pytest.raises(ConfigError, match="holds no graph.*lerobot-near-graph --policy_path"):
        loaded.select_action({"observation.state": torch.zeros(1, 28), OBS_GOAL: torch.zeros(1, 28)})

    cfg = config_cls(device="cpu", push_to_hub=False)
    policy = make_policy(cfg, ds_meta=ds.meta)
    assert cfg.goal_dims == [19, 20, 21] and cfg.graph_built.num_nodes == len(policy.graph_node_goals) > 1
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=False))))
    loss, _ = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and next(policy.energy.parameters()).grad is not None
    policy.eval()
    frames = ds.hf_dataset.with_format("torch")["observation.state"]
    obs = pre({"observation.state": frames[0][None], OBS_GOAL: frames[139][None]})
    with torch.inference_mode():
        action = post(policy.select_action(obs))
    assert action.shape == (1, 5) and torch.isfinite(action).all() and "subgoal_node" in policy.plan_log[0]


def test_a_near_graph_without_goal_dims_or_object_dims_names_the_fix(tiny_dataset, tmp_path):
    from helpers import STATE_DIM
    from lerobot.policies.factory import make_policy

    ds, _ = tiny_dataset
    whole = _graph_config()
    whole.goal_groups = None
    with pytest.raises(ConfigError, match="clamps every dim.*goal_groups='\\[objects\\]'"):
        make_policy(whole, ds_meta=ds.meta)
    # a dataset whose state names hold no object: the default goal_groups cannot resolve
    meta = type("Meta", (), {})()
    meta.features = {
        **ds.meta.features,
        "observation.state": {
            **ds.meta.features["observation.state"],
            "names": [f"joint_{i}" for i in range(STATE_DIM)],
        },
    }
    with pytest.raises(ConfigError, match="goal_groups=\\['objects'\\] do not fit this dataset"):
        _graph_config().set_dataset_feature_metadata(meta.features)


def _features():
    from lerobot.configs.types import FeatureType, PolicyFeature

    return (
        {
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(28,)),
            "observation.goal": PolicyFeature(type=FeatureType.STATE, shape=(28,)),
        },
        {"action": PolicyFeature(type=FeatureType.ACTION, shape=(5,))},
    )


@pytest.fixture(scope="module")
def near_checkpoint(tiny_dataset, tmp_path_factory):
    """A briefly trained NEaR checkpoint folder, as lerobot-train writes one: weights, config, processors."""
    from helpers import make_tiny_policy, train

    ds, _ = tiny_dataset
    policy, pre, post = make_tiny_policy(ds, goal_groups=["objects"])
    train(policy, pre, ds, steps=3, batch_size=16)
    folder = tmp_path_factory.mktemp("near_ckpt")
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    return folder


def test_lerobot_near_graph_turns_a_near_checkpoint_into_one_lerobot_eval_loads(
    near_checkpoint, tiny_dataset, tmp_path
):
    ds, _ = tiny_dataset
    out = tmp_path / "graph"
    summary = build_graph_checkpoint(
        BuildGraphConfig(
            policy_path=str(near_checkpoint),
            dataset_root=str(ds.root),
            output_dir=str(out),
            graph_reach_steps=40.0,
        )
    )
    assert summary["nodes"] > 1 and summary["frames"] == ds.meta.total_frames
    config = json.loads((out / "config.json").read_text())
    assert config["type"] == "near_graph" and config["graph_reach_steps"] == 40.0
    from safetensors.torch import load_file

    near, graph = load_file(near_checkpoint / "model.safetensors"), load_file(out / "model.safetensors")
    assert set(graph) - set(near) == {
        f"graph_{k}" for k in ("node_goals", "dwell", "edges", "steps", "cell", "origin")
    }
    assert all(torch.equal(near[k], graph[k]) for k in near)  # NEaR's weights, unchanged

    # nothing is replaced unasked, and only a near_graph folder is replaced
    again = BuildGraphConfig(policy_path=str(near_checkpoint), dataset_root=str(ds.root), output_dir=str(out))
    with pytest.raises(OutputExistsError, match="--overwrite=true"):
        build_graph_checkpoint(again)
    again.overwrite, again.output_dir = True, str(near_checkpoint)
    with pytest.raises(OutputExistsError, match="is not a near_graph checkpoint"):
        build_graph_checkpoint(again)
    # a near_graph folder as input, and another dataset than the checkpoint's
    with pytest.raises(CheckpointError, match="takes a 'near' one"):
        build_graph_checkpoint(
            BuildGraphConfig(policy_path=str(out), dataset_root=str(ds.root), output_dir=str(tmp_path / "x"))
        )
    from helpers import write_dataset

    other, _ = write_dataset(tmp_path / "other", n_episodes=2, length=40, seed=9, repo_id="local/other")
    with pytest.raises(ConfigError, match="is not the dataset"):
        build_graph_checkpoint(
            BuildGraphConfig(
                policy_path=str(near_checkpoint), dataset_root=str(other.root), output_dir=str(tmp_path / "y")
            )
        )
    assert not any((tmp_path / d).exists() for d in "xy")

    # a config.json that promises a graph its weights do not hold
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in near_checkpoint.iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    (broken / "config.json").write_text((out / "config.json").read_text())
    from lerobot.policies.factory import get_policy_class

    with pytest.raises(CheckpointError, match="graph_"):
        get_policy_class("near_graph").from_pretrained(broken)


def test_the_benchmark_builds_and_evaluates_the_layer_on_a_near_run(
    near_checkpoint, tiny_dataset, tmp_path, monkeypatch
):
    """benchmarks/graph_stage.py: a NEaR run on a dataset with a near_graph config builds the layer on the
    run's last checkpoint with that config's settings (lerobot-near-graph, for real) and evaluates it with the
    budget's episodes (lerobot-eval itself is tested end to end elsewhere); no config or another method: no
    stage."""
    import shutil
    from dataclasses import replace

    from benchmarks import common, graph_stage, run_benchmark, stages
    from benchmarks.options import RunOptions

    ds, _ = tiny_dataset
    configs = tmp_path / "configs"
    configs.mkdir()
    settings = {"graph_reach_steps": 24, "graph_min_dwell": 0}
    (configs / "near_graph_scene_play.json").write_text(json.dumps(settings))
    monkeypatch.setattr(graph_stage, "CONFIGS", configs)
    evaluated = []

    def fake_evaluate(ckpt, out, episodes, device, env, task, batch_size):
        evaluated.append((Path(ckpt), episodes, task, batch_size))
        return {"per_task": {"1": 50.0}, "overall": 50.0, "eval_s": 1.0}

    monkeypatch.setattr(stages, "evaluate", fake_evaluate)
    budget = replace(run_benchmark.BUDGETS["smoke"], eval_episodes=3)
    options = RunOptions(budget_name="smoke", threads=1, eval_batch_size=2)
    data = ("local/near_tiny", ds.root)
    run = stages.Run(
        "near", "scene-play", 0, budget, data, tmp_path / "run", options, common.subprocess_env(1)
    )
    shutil.copytree(near_checkpoint, run.last_checkpoint)
    result = run.near_graph()
    graph = json.loads((run.run_dir / "graph" / "config.json").read_text())
    assert (
        graph["type"] == "near_graph" and graph["graph_reach_steps"] == 24 and graph["graph_min_dwell"] == 0
    )
    assert evaluated == [(run.run_dir / "graph", 3, "scene-v0", 2)]
    assert result["final"] == {
        "episodes_per_task": 3,
        "per_task": {"1": 50.0},
        "overall": 50.0,
        "eval_s": 1.0,
    }
    assert result["graph"]["nodes"] > 1 and result["settings"] == settings
    assert {run.run_dir / n for n in ("graph.json", "graph", "graph_eval")} <= set(run.outputs("near_graph"))
    assert replace(run, method="gciql").near_graph() is None
    assert replace(run, dataset="puzzle-3x3-play").near_graph() is None
    assert len(evaluated) == 1


@pytest.mark.slow
def test_lerobot_eval_runs_the_graph_checkpoint_by_path_and_lerobot_train_builds_one(
    near_checkpoint, tiny_dataset, tmp_path
):
    ds, _ = tiny_dataset
    out = tmp_path / "graph"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    build = subprocess.run(
        [
            str(BIN / "lerobot-near-graph"),
            f"--policy_path={near_checkpoint}",
            f"--dataset_root={ds.root}",
            f"--output_dir={out}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert build.returncode == 0, build.stderr[-3000:]
    assert json.loads(build.stdout.strip().splitlines()[-1])["output_dir"] == str(out)
    run = subprocess.run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={out}",
            "--policy.device=cpu",
            "--env.type=ogbench",
            "--env.task=cube-single-v0",
            "--env.task_ids=[1]",
            "--env.episode_length=12",
            "--env.render_goal=false",
            "--env.video=false",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            f"--output_dir={tmp_path / 'eval'}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    # lerobot-train builds the graph itself from the training dataset, and the checkpoint it saves holds it
    train = subprocess.run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=near_graph",
            "--policy.goal_groups=[objects]",
            "--policy.device=cpu",
            *TINY_TRAIN_FLAGS,
            "--policy.n_action_steps=2",
            "--policy.push_to_hub=false",
            "--dataset.repo_id=local/near_tiny",
            f"--dataset.root={ds.root}",
            "--steps=2",
            "--batch_size=8",
            "--num_workers=0",
            "--save_freq=2",
            "--wandb.enable=false",
            f"--output_dir={tmp_path / 'train'}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert train.returncode == 0, train.stderr[-3000:]
    saved = json.loads(
        (tmp_path / "train" / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text()
    )
    assert saved["type"] == "near_graph" and saved["graph_built"]["num_nodes"] > 1
    missing = subprocess.run(
        [str(BIN / "lerobot-near-graph"), f"--policy_path={near_checkpoint}"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert missing.returncode != 0 and "--dataset_root" in missing.stderr and "--output_dir" in missing.stderr


def test_the_go_no_go_counts_a_subgoal_as_reached_when_a_later_call_starts_in_it():
    from benchmarks.subgoal_reach import subgoal_reach

    def call(node, sub):
        return {"node": torch.tensor([node]), "subgoal_node": torch.tensor([sub])}

    # handed 4 (then 4 again: the same one), reached; handed 7, never reached; then the goal itself (GOAL)
    log = [call(1, 4), call(2, 4), call(4, 7), call(5, 7), call(6, GOAL), call(8, GOAL)]
    assert subgoal_reach(log, row=0, n_calls=len(log)) == (2, 1)
    assert subgoal_reach(log, row=0, n_calls=2) == (1, 0)  # the episode ended before node 4


def test_the_go_no_go_also_counts_a_subgoal_reached_within_a_cell():
    from benchmarks.subgoal_reach import subgoal_reach

    cells = np.array([[0, 0], [5, 5], [6, 4], [9, 9]])
    log = [
        {"node": torch.tensor([0]), "subgoal_node": torch.tensor([1])},
        {"node": torch.tensor([2]), "subgoal_node": torch.tensor([3])},
    ]
    assert subgoal_reach(log, 0, 2) == (2, 0)
    assert subgoal_reach(log, 0, 2, cells) == (2, 1)  # node 2 is one cell from subgoal 1 on every dim


def test_a_chunk_between_two_actions_leaves_the_plans_log_to_the_plan(graph_policy):
    """predict_action_chunk plans from another state without touching the episode: the next select_action
    that replans logs its own subgoal, and one that does not replan leaves the log as it was."""
    policy, _, _ = graph_policy
    state, goal, _, _ = _far_goal(policy)
    elsewhere = policy.memory.states[60:61].clone()
    expected = policy.planning_goal(state, goal)[1]
    assert int(expected["subgoal_node"][0]) != GOAL
    other = policy.planning_goal(elsewhere, goal)[1]
    assert other["subgoal_node"].tolist() != expected["subgoal_node"].tolist()
    obs = {"observation.state": state, "observation.goal": goal}
    with torch.inference_mode():
        for first_a_chunk in (True, False):
            policy.reset()
            if first_a_chunk:
                policy.predict_action_chunk({"observation.state": elsewhere, "observation.goal": goal})
            policy.select_action(obs)  # replans from `state`
            policy.predict_action_chunk({"observation.state": elsewhere, "observation.goal": goal})
            policy.select_action(obs)  # K = 2: no new plan
            assert len(policy.plan_log) == 1
            assert policy.plan_log[0]["subgoal_node"].tolist() == expected["subgoal_node"].tolist()
            assert policy.plan_log[0]["node"].tolist() == expected["node"].tolist()


def test_the_graph_index_lasts_across_episodes_and_is_made_again_after_a_load(graph_policy):
    policy, _, _ = graph_policy
    graph = policy.graph
    state, goal, _, _ = _far_goal(policy)
    policy.planning_goal(state, goal)
    cached = dict(graph._to_goal)
    assert cached  # the goal's Dijkstra
    policy.reset()
    policy.reset()
    assert policy.graph is graph and graph._to_goal.keys() >= cached.keys()
    policy.load_state_dict(policy.state_dict())
    assert policy.graph is not graph  # new weights: a new index over them
    assert np.array_equal(policy.graph.cells, graph.cells)


def test_the_plan_log_says_how_far_a_goal_snapped_and_whether_the_data_holds_a_path(graph_policy, caplog):
    policy, _, _ = graph_policy
    graph, dims = policy.graph, policy.goal_dim_index
    state, goal, _, _ = _far_goal(policy)
    _, info = policy.planning_goal(state, goal)
    assert info["snap_cells"].tolist() == [0] and info["goal_snap_cells"].tolist() == [0]
    assert info["has_path"].tolist() == [True] and np.isfinite(info["cost_to_go"][0])
    # a goal three cells beyond the data's highest configuration on the first goal dim
    far = goal.clone()
    far[0, dims[0]] = float(graph.node_goals[:, 0].max() + 3 * graph.cell[0])
    policy._warned_goals.clear()
    with caplog.at_level("WARNING", logger="lerobot_near.policies.near_graph.modeling_near_graph"):
        for _ in range(3):  # every replanning call of an episode
            _, info = policy.planning_goal(state, far)
    assert int(info["goal_snap_cells"][0]) >= 3
    assert len([r for r in caplog.records if "cells from every configuration" in r.message]) == 1
    # from a configuration the data never leaves toward the goal's: no path, NEaR gets the goal as it is
    goal_node = int(policy.planning_goal(state, goal)[1]["goal_node"][0])
    stuck = np.flatnonzero(~np.isfinite(graph.to_goal(goal_node)[0]))
    assert len(stuck)
    cornered = state.clone()
    cornered[:, dims] = torch.as_tensor(graph.node_goals[stuck[:1]])
    target, info = policy.planning_goal(cornered, goal)
    assert info["has_path"].tolist() == [False] and info["subgoal_node"].tolist() == [GOAL]
    assert torch.equal(target, goal)


def test_a_run_time_flag_for_the_built_grid_is_refused_naming_the_build(tmp_path):
    """lerobot-eval --policy.path=<near_graph checkpoint> --policy.graph_cell_radii=2 parses the checkpoint's
    config with the flag (LeRobot's PreTrainedConfig.from_pretrained): refused there, before any env or
    weights; the run-time settings pass."""
    from lerobot.configs import PreTrainedConfig

    shipped = Path(__file__).parents[1] / "pretrained" / "near-graph-scene-play"
    ok = PreTrainedConfig.from_pretrained(str(shipped), cli_overrides=["--graph_reach_steps=40"])
    assert ok.graph_reach_steps == 40 and ok.graph_built.num_nodes > 0
    for flag in ("--graph_cell_radii=2", "--graph_cell_sizes=[1,1,1,1,1,1,1,1,1]"):
        with pytest.raises(ConfigError, match="cannot change it.*lerobot-near-graph --policy_path"):
            PreTrainedConfig.from_pretrained(str(shipped), cli_overrides=[flag])


def test_the_build_refuses_a_dataset_whose_stats_cannot_be_compared(near_checkpoint, tiny_dataset, tmp_path):
    from lerobot_near.core.checkpoints import check_same_data

    ours = {"observation.state": {"mean": torch.zeros(28), "std": torch.ones(28)}}
    with pytest.raises(ConfigError, match="cannot tell whether .* is the dataset"):
        check_same_data(ours, {"observation.state": {"count": [5]}}, "data", "ckpt")
    with pytest.raises(ConfigError, match="cannot tell whether"):
        check_same_data({"observation.state": {}}, {"observation.state": {}}, "data", "ckpt")
    check_same_data(ours, {"observation.state": {"mean": [0.0] * 28, "std": [1.0] * 28}}, "data", "ckpt")


@pytest.mark.parametrize("name", ["near-graph-scene-play", "near-graph-cube-double-play"])
def test_the_nearest_node_is_a_full_scans_on_a_shipped_graph(name):
    """Off-grid cells snap to the node a full L1 scan finds (the lowest index among ties), at its distance."""
    from safetensors.numpy import load_file

    from lerobot_near.policies.near_graph.graph import TENSORS

    weights = load_file(Path(__file__).parents[1] / "pretrained" / name / "model.safetensors")
    graph = GoalGraph.from_tensors({k: weights[f"graph_{k}"] for k in TENSORS})
    rng = np.random.default_rng(0)
    keys = graph.cells[rng.integers(0, graph.num_nodes, 300)] + rng.integers(
        -4, 5, (300, graph.cells.shape[1])
    )
    nodes, snap = graph.lookup(keys)
    full = np.abs(graph.cells[None].astype(np.int64) - keys[:, None]).sum(-1)
    assert (snap > 0).sum() > 200  # most keys are off the data's cells
    assert np.array_equal(nodes, full.argmin(1)) and np.array_equal(snap, full.min(1))
