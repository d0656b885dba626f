"""The peer rows (LeRobot's ACT / Diffusion Policy on our data, ``uvla baseline lerobot``) and the
blind baseline (``uvla baseline blind``): import workaround, training, stats, adapter, results, CLI."""

from __future__ import annotations

import json
import sys
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from unified_vla.baselines.blind import blind_baseline, episode_blind_success, training_target_pairs
from unified_vla.baselines.lerobot_peers import (
    ACTION_KEY,
    STATE_KEY,
    PeerFrames,
    PeerPolicy,
    build_policy,
    dataset_stats,
    evaluate_peer,
    image_stats,
    import_lerobot_policies,
    make_config,
    read_layout,
    train_peer,
)
from unified_vla.cli.main import app
from unified_vla.embodiment import load_embodiment
from unified_vla.envs.registration import register_all
from unified_vla.errors import ConfigError
from unified_vla.evaluation.runner import EVAL_SEED_BASE, evaluate

NAV = "uvla/MobileNav-v0"
# Small enough to train in seconds on one core; every other field is make_config's.
TINY = {
    "act": {"dim_model": 32, "n_heads": 2, "dim_feedforward": 64, "n_encoder_layers": 1, "n_vae_encoder_layers": 1,
            "latent_dim": 8},
    "diffusion": {"down_dims": (16, 32), "diffusion_step_embed_dim": 16, "spatial_softmax_num_keypoints": 8,
                  "n_groups": 4, "num_inference_steps": 2},
}


@pytest.fixture(scope="module")
def nav_data(tmp_path_factory):
    """Two expert MobileNav episodes at 64x64 (the suite's smallest side), as uvla collect writes them."""
    from unified_vla.data.collect import collect

    root = tmp_path_factory.mktemp("peers") / "nav"
    collect(NAV, episodes=2, out=root, seed=0, noise=0.3)
    return root


def test_the_import_workaround_loads_act_and_diffusion_without_groot():
    lerobot = import_lerobot_policies()
    assert lerobot.ACTPolicy.name == "act" and lerobot.DiffusionPolicy.name == "diffusion"
    groot = sys.modules["lerobot.policies.groot"]
    assert "stub" in groot.__doc__ and not hasattr(groot, "GrootPolicy")  # its __init__ (groot_n1) never ran
    assert "lerobot.policies.groot.groot_n1" not in sys.modules


def test_image_stats_are_numpys_over_the_frames_lerobot_feeds(nav_data):
    layout = read_layout(nav_data)
    frames = PeerFrames(layout, history=False)
    key = layout.image_keys[0]
    images = np.stack([frames[i][key].numpy() for i in range(len(frames))]).astype(np.float64)  # [N, 3, h, w] in [0, 1]
    stats = image_stats(nav_data, key)
    assert stats["mean"].shape == stats["std"].shape == (3, 1, 1)
    np.testing.assert_allclose(stats["mean"].ravel(), images.mean(axis=(0, 2, 3)), rtol=1e-5)
    np.testing.assert_allclose(stats["std"].ravel(), images.std(axis=(0, 2, 3)), rtol=1e-4)
    np.testing.assert_allclose(stats["max"].ravel(), images.max(axis=(0, 2, 3)), rtol=1e-6)
    assert (stats["std"] > 0.02).all()  # LeRobot 0.4.4's meta/stats.json holds ~1/9 of it


def test_action_stats_are_over_the_plan_labels_and_frames_carry_them(nav_data):
    layout = read_layout(nav_data)
    body = load_embodiment(layout.embodiment)
    assert (layout.chunk, layout.action_width) == (body.chunk_size, body.num_action_channels)
    frames = PeerFrames(layout, history=False)
    labels = np.concatenate([frames[i][ACTION_KEY].numpy() for i in range(len(frames))])  # [N * chunk, c]
    stats = dataset_stats(layout)
    np.testing.assert_allclose(stats[ACTION_KEY]["mean"], labels.mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(stats[ACTION_KEY]["max"], labels.max(0), rtol=1e-6)
    item = PeerFrames(layout, history=True)[0]
    assert item[STATE_KEY].shape == (1, layout.state_width) and item[layout.image_keys[0]].shape == (1, 3, 64, 64)
    assert item[ACTION_KEY].shape == (layout.chunk, layout.action_width) and not item["action_is_pad"].any()
    assert "task" not in item  # the peers read no instruction


@pytest.mark.parametrize("policy", ["act", "diffusion"])
def test_lerobots_training_step_fits_one_batch(nav_data, policy):
    """LeRobot's update_policy on one fixed batch (noise and timesteps reseeded each step): the loss falls."""
    from accelerate import Accelerator
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    lerobot = import_lerobot_policies()
    torch.manual_seed(0)
    layout = read_layout(nav_data)
    config = make_config(policy, layout, TINY[policy])
    model = build_policy(policy, config)
    pre, _ = lerobot.make_pre_post_processors(config, dataset_stats=dataset_stats(layout))
    frames = PeerFrames(layout, history=config.observation_delta_indices is not None)
    batch = pre(next(iter(torch.utils.data.DataLoader(frames, batch_size=4, shuffle=False))))
    optimizer_config = config.get_optimizer_preset()
    optimizer_config.lr = 1e-3  # the presets' 1e-5 / 1e-4 need thousands of steps to move
    optimizer = optimizer_config.build(model.get_optim_params())
    tracker = MetricsTracker(4, layout.frames, layout.episodes, {k: AverageMeter(k) for k in ("loss", "grad_norm", "lr", "update_s")})
    losses = []
    for _ in range(12):
        torch.manual_seed(1)
        tracker, _ = lerobot.update_policy(tracker, model, batch, optimizer, optimizer_config.grad_clip_norm,
                                           accelerator=Accelerator(cpu=True))
        losses.append(tracker.loss.val)
    assert np.isfinite(losses).all()
    # without learning the loss would stay put (same batch, same noise); ACT's falls ~5x in 12 steps,
    # Diffusion's epsilon-prediction loss (~1 at the start) by ~30%
    assert np.mean(losses[-3:]) < 0.8 * np.mean(losses[:3]), losses


def _reference_results():
    """What uvla eval's runner writes for one episode (a still policy)."""
    body = load_embodiment("sim_base")
    still = SimpleNamespace(processor=SimpleNamespace(chunk_steps=lambda body: body.chunk_size),
                            predict_batch=lambda obs: [np.zeros((body.chunk_size, body.num_action_channels), np.float32)] * len(obs))
    return evaluate(still, NAV, 1, dataset="sim_base", progress=False)


@pytest.mark.parametrize("policy", ["act", "diffusion"])
def test_a_trained_peer_reloads_and_turns_env_observations_into_native_chunks(nav_data, tmp_path, policy):
    lerobot = import_lerobot_policies()
    record = train_peer(policy, nav_data, tmp_path, steps=2, batch_size=4, overrides=TINY[policy], progress=False)
    assert record["steps"] == 2 and record["method"] == f"lerobot-{policy}" and not record["stopped_at_time_limit"]
    assert json.loads((tmp_path / "train.json").read_text())["config"]["pretrained_backbone_weights"] is None
    layout = read_layout(nav_data)
    peer = PeerPolicy.load(tmp_path / "model", layout)
    body = load_embodiment("sim_base")
    assert peer.processor.chunk_steps(body) == body.chunk_size == 8
    register_all()
    env = gym.make(NAV)
    observations = [env.reset(seed=s)[0] for s in (1, 2)]
    env.close()
    chunks = peer.predict_batch(observations)
    assert len(chunks) == 2 and all(c.shape == (8, body.num_action_channels) and c.dtype == np.float32 for c in chunks)
    # The un-normaliser maps the model's output onto the native channels with the label stats:
    # ACT's mean/std sends 0 to each channel's mean, Diffusion's min/max sends 0 to its mid-range.
    stats = dataset_stats(layout)[ACTION_KEY]
    native = peer.postprocessor(torch.zeros(1, 8, body.num_action_channels)).numpy()[0, 0]
    expected = stats["mean"] if policy == "act" else (stats["min"] + stats["max"]) / 2
    np.testing.assert_allclose(native, expected, rtol=1e-5, atol=1e-6)
    # ... and is LeRobot's: the same as its own pipeline built from the stats.
    _, post = lerobot.make_pre_post_processors(peer.model.config, dataset_stats=dataset_stats(layout))
    np.testing.assert_allclose(post(torch.ones(1, 8, 3)).numpy(), peer.postprocessor(torch.ones(1, 8, 3)).numpy())


def _reference_results():
    """What uvla eval's runner writes for one episode (a still policy)."""
    body = load_embodiment("sim_base")
    still = SimpleNamespace(processor=SimpleNamespace(chunk_steps=lambda body: body.chunk_size),
                            predict_batch=lambda obs: [np.zeros((body.chunk_size, body.num_action_channels), np.float32)] * len(obs))
    return evaluate(still, NAV, 1, dataset="sim_base", progress=False)


def test_the_evaluation_writes_uvla_evals_results_plus_the_peers_keys(nav_data, tmp_path):
    """One policy suffices: evaluate_peer is the same for both (their predict paths are tested above)."""
    train_peer("act", nav_data, tmp_path, steps=1, batch_size=4, overrides=TINY["act"], progress=False)
    summary = evaluate_peer(tmp_path, NAV, episodes=2, split="heldout", progress=False)
    written = json.loads((tmp_path / "results-heldout.json").read_text())
    assert written == json.loads(json.dumps(summary))
    reference = _reference_results()
    assert set(reference) <= set(written) and set(written["records"][0]) == set(reference["records"][0])
    assert set(written) - set(reference) >= {"method", "steps", "wall_clock_s", "blind_baseline"}
    assert [r["seed"] for r in written["records"]] == [EVAL_SEED_BASE, EVAL_SEED_BASE + 1]
    assert written["execute_steps"] == 4 and written["split"] == "heldout"  # MobileNav's replan_every of the 8-step chunk
    assert written["blind_baseline"]["split"] == "heldout" and 0 <= written["blind_baseline"]["success_rate"] <= 1


# ---- the blind baseline -------------------------------------------------------------------------


def test_training_target_pairs_are_the_targets_train_episodes_draw():
    register_all()
    env = gym.make(NAV).unwrapped
    seen = set()
    for seed in range(150):
        env.reset(seed=seed)
        goal = env.landmarks[env.target]
        seen.add((goal["colour"], goal["kind"]))
    env.close()
    assert seen == set(training_target_pairs()) and len(seen) == 8  # 4 colours x 3 kinds, 4 held out


def test_the_blind_baseline_equals_brute_force_over_landmark_choices():
    """For each episode, drive (teleport) to every landmark a blind policy cannot rule out and let the
    env say whether that succeeds; the mean over those choices is the episode's blind success."""
    register_all()
    result = blind_baseline(NAV, episodes=6)
    env = gym.make(NAV).unwrapped
    known = training_target_pairs()
    for record in result["records"]:
        env.reset(seed=record["seed"])
        outcomes = []
        for landmark in env.landmarks:
            if (landmark["colour"], landmark["kind"]) not in known:
                continue
            env.reset(seed=record["seed"])
            env.data.qpos[env._qpos[:2]] = landmark["xy"]  # park on the landmark
            env.data.ctrl[env._act[:2]] = landmark["xy"]
            *_, info = env.step(np.zeros(3, np.float32))
            outcomes.append(info["success"])
        assert record["blind"] == pytest.approx(np.mean(outcomes))
    env.close()
    assert result["success_rate"] == pytest.approx(np.mean([r["blind"] for r in result["records"]]))
    assert result["uniform_success_rate"] == pytest.approx(1 / 3)


def test_episode_blind_success_rules_out_never_targeted_pairs():
    room = [{"colour": "red", "kind": "crate"}, {"colour": "red", "kind": "door"}, {"colour": "blue", "kind": "door"}]
    known = frozenset({("red", "door"), ("blue", "door")})
    assert episode_blind_success(room, 1, known) == 0.5
    assert episode_blind_success(room, 0, known) == 0.0
    assert episode_blind_success(room, 0, frozenset()) == pytest.approx(1 / 3)  # nothing to rule out


# ---- the command line ---------------------------------------------------------------------------

runner = CliRunner()


def _one_error_line(result, named: str) -> None:
    assert result.exit_code == 2, result.output
    message = " ".join(result.output.split())  # undo rich's wrapping at the console's width
    assert message.startswith("error:") and message.count("error:") == 1 and named in message, result.output
    assert "Traceback" not in result.output


@pytest.mark.parametrize(("args", "named"), [
    (["--policy", "bc"], "'--policy' has value 'bc'"),
    (["--env", "uvla/NoSuchEnv-v0"], "'--env' has value 'uvla/NoSuchEnv-v0'"),
    (["--split", "test"], "'--split' has value 'test'"),
    (["--episodes", "0"], "'--episodes' has value 0"),
    (["--steps", "0"], "'--steps' has value 0"),
    (["--seconds", "-5"], "'--seconds' has value -5"),
    (["--dataset", "no/such/dataset"], "'--dataset' has value 'no/such/dataset'"),
])
def test_cli_lerobot_bad_input_is_one_error_line_naming_the_option(nav_data, tmp_path, args, named):
    base = {"--policy": "act", "--dataset": str(nav_data), "--env": NAV, "--steps": "1"}
    for option, value in zip(args[::2], args[1::2]):
        base[option] = value
    result = runner.invoke(app, ["baseline", "lerobot", *[x for kv in base.items() for x in kv], "--out", str(tmp_path)])
    _one_error_line(result, named)


def test_cli_lerobot_without_a_budget_says_so(nav_data, tmp_path):
    result = runner.invoke(app, ["baseline", "lerobot", "--policy", "act", "--dataset", str(nav_data), "--env", NAV,
                                 "--out", str(tmp_path)])
    _one_error_line(result, "--steps/--seconds")


@pytest.mark.parametrize(("args", "named"), [
    (["--env", "uvla/NoSuchEnv-v0"], "'--env' has value 'uvla/NoSuchEnv-v0'"),
    (["--env", NAV, "--split", "test"], "'--split' has value 'test'"),
    (["--env", NAV, "--episodes", "0"], "'--episodes' has value 0"),
])
def test_cli_blind_bad_input_is_one_error_line(args, named):
    _one_error_line(runner.invoke(app, ["baseline", "blind", *args]), named)


def test_cli_blind_prints_the_baseline_and_says_where_it_is_not_computed(tmp_path):
    result = runner.invoke(app, ["baseline", "blind", "--env", NAV, "--episodes", "5", "--out", str(tmp_path / "b.json")])
    assert result.exit_code == 0, result.output
    written = json.loads((tmp_path / "b.json").read_text())
    assert f"{written['success_rate']:.1%}" in result.output and len(written["records"]) == 5
    result = runner.invoke(app, ["baseline", "blind", "--env", "uvla/TabletopPickPlace-v0"])
    assert result.exit_code == 0 and "not computed for uvla/TabletopPickPlace-v0" in result.output


def test_peer_frames_open_the_dataset_with_the_checks_every_reader_gets(nav_data, tmp_path):
    """PeerFrames goes through open_local_lerobot like the trainer's reader: a dataset whose meta/info.json claims more
    frames than its data files hold is refused naming the field and the file, instead of LeRobot sampling past the
    last row."""
    import shutil

    broken = tmp_path / "nav"
    shutil.copytree(nav_data, broken)
    info_path = broken / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["total_frames"] += 5
    info_path.write_text(json.dumps(info))
    layout = read_layout(nav_data)
    assert len(PeerFrames(layout, history=False)) == json.loads((nav_data / "meta" / "info.json").read_text())["total_frames"]
    with pytest.raises(ConfigError, match="total_frames") as raised:
        PeerFrames(read_layout(broken), history=False)
    assert raised.value.field == "total_frames" and str(info_path) in str(raised.value)
