"""lerobot-near-release: a trained checkpoint becomes a small release folder that acts exactly like the
checkpoint's EMA weights, carries a model card, refuses to replace foreign folders, and uploads as it is."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from helpers import make_tiny_policy, tiny_near_settings, train

from lerobot_near.core.atomic import OutputExistsError
from lerobot_near.policies.near.modeling_near import NEaRPolicy
from lerobot_near.tools import release

RELEASE_FILES = {
    "README.md",
    "config.json",
    "model.safetensors",
    "train_config.json",
    "policy_preprocessor.json",
    "policy_preprocessor_step_4_normalizer_processor.safetensors",
    "policy_preprocessor_step_5_goal_normalizer.safetensors",
    "policy_postprocessor.json",
    "policy_postprocessor_step_0_unnormalizer_processor.safetensors",
}


@pytest.fixture(scope="module")
def checkpoint(tiny_dataset, tmp_path_factory):
    """A trained tiny NEaR saved as lerobot-train saves it (policy, processors, train config)."""
    ds, _ = tiny_dataset
    policy, pre, post = make_tiny_policy(ds)
    train(policy, pre, ds, steps=30)
    folder = tmp_path_factory.mktemp("ckpt") / "pretrained_model"
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    train_config = {"steps": 30, "dataset": {"repo_id": "local/near_tiny", "root": str(ds.root)}}
    (folder / "train_config.json").write_text(json.dumps(train_config))
    return folder


RESULT = {
    "method": "near",
    "dataset": "play",
    "seed": 0,
    "steps": 30,
    "batch_size": 64,
    "budget": "cpu-1h",
    "final": {
        "episodes_per_task": 50,
        "per_task": {"1": 96.0, "2": 90.0, "3": 88.0, "4": 70.0, "5": 62.0},
        "overall": 81.2,
    },
    "machine": {"cpu_model": "AMD EPYC", "cpu_flags": ["avx2", "avx512_bf16"]},
    "threads": 1,
    "use_amp": True,
    "train_wall_s": 3600.0,
    "revision": "0123abcd",
    "policy_recipe": {"n_layers": 2, "optimizer_lr": 0.001},
}


def policy_config(folder):
    return json.loads((folder / "config.json").read_text())


def ds_info(folder):
    root = json.loads((folder / "train_config.json").read_text())["dataset"]["root"]
    return json.loads((Path(root) / "meta" / "info.json").read_text())


def test_release_acts_like_the_checkpoint_with_only_inference_weights(checkpoint, tmp_path):
    result_path = tmp_path / "result.json"
    result_path.write_text(json.dumps(RESULT))
    dest = tmp_path / "near-cube-single-play"
    golden = tmp_path / "golden.json"
    release.build_release(
        release.ReleaseConfig(
            policy_path=str(checkpoint),
            result_path=str(result_path),
            output_dir=str(dest),
            golden_path=str(golden),
        )
    )
    assert {f.name for f in dest.iterdir()} == RELEASE_FILES
    config = json.loads((dest / "config.json").read_text())
    assert config["use_ema"] is False and config["use_amp"] is False
    assert config["device"] is None  # no fixed device: loaded on a GPU machine it goes to the GPU
    assert not any(k.startswith("ema") for k in NEaRPolicy.from_pretrained(dest).state_dict())
    released, trained = ((d / "model.safetensors").stat().st_size for d in (dest, checkpoint))
    assert released < 0.6 * trained
    # same actions as the checkpoint (which acts with its EMA weights), at the same observations and seed
    fixture = json.loads(golden.read_text())
    assert len(fixture["observations"]) == 5 and fixture["seed"] == 0
    expected = release.actions_at(checkpoint, fixture["observations"])
    assert torch.allclose(torch.tensor(fixture["actions"]), torch.tensor(expected), atol=1e-6)
    card = (dest / "README.md").read_text()
    assert "| 96 | 90 | 88 | 70 | 62 | **81.2** |" in card and "0123abcd" in card and "avx512_bf16" in card
    assert "--budget=cpu-1h --datasets=play --methods=near --seeds=0" in card
    assert "recipe: n_layers 2, optimizer_lr 0.001" in card
    # the measured success is also the hub's model-index metadata, overall first, then each task
    from huggingface_hub import ModelCard

    evals = ModelCard(card).data.eval_results
    assert [e.metric_value for e in evals] == [81.2, 96.0, 90.0, 88.0, 70.0, 62.0]
    assert evals[0].dataset_name == "OGBench cube-single-play" and evals[0].metric_type == "success_rate"
    assert ModelCard(card).data.model_name == "near-cube-single-play"
    # what the card says about the run comes from the run's files: its EMA setting and its dataset's size
    assert f"moving average of the weights (decay {policy_config(checkpoint)['ema_decay']})" in card
    assert f"`local/near_tiny`, {ds_info(checkpoint)['total_episodes']} train episodes" in card


def test_release_replaces_only_a_release_folder(checkpoint, tmp_path):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("x")
    cfg = release.ReleaseConfig(policy_path=str(checkpoint), output_dir=str(user), overwrite=True)
    with pytest.raises(OutputExistsError, match="not a release folder"):
        release.build_release(cfg)
    assert (user / "notes.txt").read_text() == "x"
    dest = tmp_path / "rel"
    release.build_release(release.ReleaseConfig(policy_path=str(checkpoint), output_dir=str(dest)))
    with pytest.raises(OutputExistsError, match="--overwrite=true"):
        release.build_release(release.ReleaseConfig(policy_path=str(checkpoint), output_dir=str(dest)))
    release.build_release(
        release.ReleaseConfig(policy_path=str(checkpoint), output_dir=str(dest), overwrite=True)
    )


def test_push_uploads_the_release_folder_as_it_is(checkpoint, tmp_path, monkeypatch):
    import huggingface_hub

    dest = tmp_path / "rel"
    release.build_release(release.ReleaseConfig(policy_path=str(checkpoint), output_dir=str(dest)))
    calls = []
    monkeypatch.setattr(
        huggingface_hub.HfApi, "create_repo", lambda self, repo_id, **kw: SimpleNamespace(repo_id=repo_id)
    )

    def upload_folder(self, *, repo_id, folder_path, **kwargs):
        calls.append((repo_id, sorted(p.name for p in Path(folder_path).iterdir())))

    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
    assert release.push_release(dest, "org/near-cube-single-play") == "org/near-cube-single-play"
    assert calls == [("org/near-cube-single-play", sorted(RELEASE_FILES))]
    (dest / "model.safetensors").write_bytes(b"broken")
    with pytest.raises(ValueError, match="cannot be read"):
        release.push_release(dest, "org/near-cube-single-play")
    assert len(calls) == 1  # a broken folder never goes up


@pytest.fixture(scope="module")
def graph_checkpoint(tiny_dataset, tmp_path_factory):
    """A tiny NEaR trained on the cube's dims, with the far-goal graph lerobot-near-graph puts above it."""
    from lerobot_near.tools.build_graph import BuildGraphConfig, build_graph_checkpoint

    ds, _ = tiny_dataset
    policy, pre, post = make_tiny_policy(ds, goal_groups=["objects"])
    train(policy, pre, ds, steps=5)
    near = tmp_path_factory.mktemp("near") / "pretrained_model"
    for part in (policy, pre, post):
        part.save_pretrained(near)
    (near / "train_config.json").write_text(json.dumps({"dataset": {"repo_id": "local/near_tiny"}}))
    graph = near.parent / "graph"
    build_graph_checkpoint(
        BuildGraphConfig(policy_path=str(near), dataset_root=str(ds.root), output_dir=str(graph))
    )
    return graph


def _acts_alike(release_folder, checkpoint) -> bool:
    """The release gives the checkpoint's actions at the golden observations."""
    observations = release.golden_observations()
    return torch.allclose(
        torch.tensor(release.actions_at(release_folder, observations)),
        torch.tensor(release.actions_at(checkpoint, observations)),
        atol=1e-6,
    )


def test_a_near_graph_release_keeps_the_graph_and_states_the_layers_success(graph_checkpoint, tmp_path):
    from lerobot_near.core.errors import ConfigError

    result = dict(RESULT)
    result_path = tmp_path / "result.json"
    result_path.write_text(json.dumps(result))
    dest = tmp_path / "near-graph-play"
    cfg = release.ReleaseConfig(
        policy_path=str(graph_checkpoint), result_path=str(result_path), output_dir=str(dest)
    )
    # NEaR's own result is not the layer's: refused before anything is written
    with pytest.raises(ConfigError, match="holds no near_graph evaluation"):
        release.build_release(cfg)
    assert not dest.exists()
    layer = {
        "final": {"episodes_per_task": 50, "per_task": {str(t): 100.0 for t in range(1, 6)}, "overall": 99.6}
    }
    result_path.write_text(json.dumps({**result, "near_graph": layer}))
    release.build_release(cfg)
    config = json.loads((dest / "config.json").read_text())
    assert config["type"] == "near_graph" and config["use_ema"] is False
    from lerobot.policies.factory import get_policy_class

    loaded = get_policy_class("near_graph").from_pretrained(dest)
    source = get_policy_class("near_graph").from_pretrained(graph_checkpoint)
    assert (
        torch.equal(loaded.graph_node_goals, source.graph_node_goals)
        and loaded.config.graph_built.num_nodes > 1
    )
    assert not any(k.startswith("ema") for k in loaded.state_dict())
    assert _acts_alike(dest, graph_checkpoint)
    card = (dest / "README.md").read_text()
    assert "with its far-goal graph" in card and f"({config['graph_built']['num_nodes']} nodes" in card
    assert "| 100 | 100 | 100 | 100 | 100 | **99.6** |" in card  # the layer's evaluation, not NEaR's
    from huggingface_hub import ModelCard

    assert ModelCard(card).data.eval_results[0].metric_value == 99.6


def _refused_before_writing(cfg, tmp_path, match: str) -> None:
    """build_release refuses cfg with a ConfigError naming the problem, and writes no release folder."""
    from lerobot_near.core.errors import ConfigError

    cfg.output_dir = str(tmp_path / "other")
    with pytest.raises(ConfigError, match=match):
        release.build_release(cfg)
    assert not (tmp_path / "other").exists()


def test_the_card_states_the_planning_speed_that_benchmarks_speed_measured(graph_checkpoint, tmp_path):
    from benchmarks import planning_speed

    # the checkpoint's own planning, from its env's five task starts, with an inference override
    policy, observations = planning_speed.load_for_planning(
        str(graph_checkpoint), {"candidate_goal_indices": [3, 5]}, "cpu"
    )
    assert policy.name == "near_graph" and len(observations) == 5
    timing = planning_speed.time_planning(policy, 9, 1, "cpu", observations=observations)
    assert timing["candidates"] == 2 * policy.config.samples_per_candidate and timing["plan_ms_per_call"] > 0
    planning = {
        **timing,
        "torch_threads": 1,
        "use_amp": False,
        "overrides": {"candidate_goal_indices": [3, 5]},
    }
    planning_path = tmp_path / "planning.json"
    planning_path.write_text(json.dumps({"machine": {"cpu_model": "AMD EPYC"}, **planning}))
    dest = tmp_path / "rel"
    cfg = release.ReleaseConfig(
        policy_path=str(graph_checkpoint), planning_path=str(planning_path), output_dir=str(dest)
    )
    release.build_release(cfg)
    card = (dest / "README.md").read_text()
    assert f"**{timing['plan_ms_per_call']:.1f} ms per replanning call**" in card
    assert (
        f"{timing['ms_per_env_step']:.1f} ms per env step" in card and "candidate_goal_indices [3, 5]" in card
    )
    # a file that is not such a timing is refused before anything is written
    planning_path.write_text(json.dumps({"overall": 98}))
    _refused_before_writing(cfg, tmp_path, "no planning timing")


def test_the_card_states_the_steps_to_success_that_profiled_eval_recorded(graph_checkpoint, tmp_path):
    from benchmarks.profiled_eval import EpisodeRecorder, summarise

    recorder = EpisodeRecorder()
    # tasks 1-5, two episodes each: task t succeeds at 40 + t and 60 + t steps, task 5's second fails
    for t in range(1, 6):
        for k, steps in enumerate((40 + t, 60 + t if t < 5 else None)):
            recorder.episodes.append(
                {
                    "task_id": t,
                    "seed": k,
                    "success": steps is not None,
                    "steps_to_success": steps,
                    "steps": 200,
                }
            )
    episodes_path = tmp_path / "episodes.json"
    episodes_path.write_text(json.dumps(summarise(recorder, n_episodes=2, eval_s=60.0)))
    dest = tmp_path / "rel"
    cfg = release.ReleaseConfig(
        policy_path=str(graph_checkpoint), episodes_path=str(episodes_path), output_dir=str(dest)
    )
    release.build_release(cfg)
    card = (dest / "README.md").read_text()
    # the median over the 9 successes (41, 42, 43, 44, 45, 61, 62, 63, 64) and each task's
    assert "a median of **45 env steps**" in card and "(tasks 1-5: 51 / 52 / 53 / 54 / 45)" in card
    assert "2 episodes per task at 90.0 % success" in card
    episodes_path.write_text(json.dumps({"overall": 98}))
    _refused_before_writing(cfg, tmp_path, "no steps to success")


def test_a_release_can_ship_a_measured_candidate_set(graph_checkpoint, tmp_path):

    dest = tmp_path / "rel"
    cfg = release.ReleaseConfig(
        policy_path=str(graph_checkpoint), candidate_goal_indices=[3, 5], output_dir=str(dest)
    )
    release.build_release(cfg)
    assert json.loads((dest / "config.json").read_text())["candidate_goal_indices"] == [3, 5]
    assert release.load_released(str(dest)).config.planning_goal_indices == [3, 5]
    assert "from 2 candidate goal indices [3, 5] x" in (dest / "README.md").read_text()
    # indices the checkpoint's horizon cannot hold are refused before anything is written
    cfg.candidate_goal_indices = [0, 99]
    _refused_before_writing(cfg, tmp_path, "outside")


def test_a_near_landmarks_release_keeps_distance_and_landmarks_and_states_the_layers_success(
    tiny_dataset, tmp_path
):
    """A near_landmarks checkpoint (NEaR, its distance and its landmark frames) becomes a release that acts
    like it from the folder alone, with the layer's success and the distance's training on the card."""
    from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors
    from safetensors.torch import load_file

    from lerobot_near.policies.near_landmarks.configuration_near_landmarks import NEaRLandmarksConfig

    ds, _ = tiny_dataset
    cfg = NEaRLandmarksConfig(
        **tiny_near_settings(), landmark_count=40, distance_hidden_dims=(32, 32), distance_batch_size=64
    )
    policy = make_policy(cfg, ds_meta=ds.meta)
    policy.config.near_weights_path = "/the/training/machine/near"  # as a run over a fixed NEaR records it
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    train(policy, pre, ds, steps=3)
    source = tmp_path / "pretrained_model"
    for part in (policy, pre, post):
        part.save_pretrained(source)
    (source / "train_config.json").write_text(json.dumps({"dataset": {"repo_id": "local/near_tiny"}}))
    stage = {
        "final": {"episodes_per_task": 100, "per_task": {str(t): 60.0 + t for t in range(6)[1:]}},
        "steps": 12000,
        "seed": 1000,
        "train_wall_s": 1560.0,
        "machine": "AMD EPYC (avx2, fma)",
        "revision": "0123abcd",
        "command": "lerobot-train --policy.type=near_landmarks --steps=12000",
    }
    result_path = tmp_path / "result.json"
    stage["final"]["overall"] = 63.0
    result_path.write_text(json.dumps({**RESULT, "near_landmarks": stage}))
    dest = tmp_path / "near-landmarks-play"
    release.build_release(
        release.ReleaseConfig(policy_path=str(source), result_path=str(result_path), output_dir=str(dest))
    )
    weights = load_file(dest / "model.safetensors")
    assert torch.equal(weights["landmark_states"], policy.landmark_states)
    assert any(k.startswith("distance.") for k in weights)
    loaded = get_policy_class("near_landmarks").from_pretrained(dest)
    assert loaded.config.landmarks_built.num_landmarks == 40
    assert loaded.config.near_weights_path is None  # a training machine's path is not shipped
    assert _acts_alike(dest, source)
    card = (dest / "README.md").read_text()
    assert "with a learned far-goal distance" in card and "40 landmark frames" in card
    assert "| 61 | 62 | 63 | 64 | 65 | **63.0** |" in card  # the layer's evaluation, not NEaR's
    assert "26 min of one core on AMD EPYC (avx2, fma)" in card and "--steps=12000" in card
