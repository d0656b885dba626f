"""A new robot's whole path, served (issue 36): a bimanual robot unlike the shipped ones (18 action and 16
state channels, three mp4 cameras of two sizes, 50 Hz, a 50-step chunk), its dataset written with LeRobot's
API, its prompt made with ``uvla prompt new``; ``prompt validate / render``, ``data check``, a 5-step
T2A -> CPT -> SFT chain, ``Policy.from_checkpoint`` from another folder with the prompt deleted, then
``uvla serve`` from there, queried with the unmodified openpi ``WebsocketClientPolicy``.

Before: ``uvla serve`` exited 2 (``unknown embodiment``) once the prompt file was gone, and with an edited
prompt on disk it advertised the edited cameras and chunk and refused every request; a 7-wide state was
served; ``--set steps=5`` failed on the shipped warm-up of 20 steps; nothing said that the prompt's 50-step
chunk is cut to the preset's 16."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from openpi_client.websocket_client_policy import WebsocketClientPolicy
from test_own_robot import _cwd, runner, write_lerobot_dataset

from unified_vla.cli.main import app

NAME = "bimanual_50hz"
FPS = 50
CHUNK = 50  # the prompt's; qwen-vla-tiny's horizon is 16
H, K = 16, 32
CAMERAS = {"top": (96, 128), "left_wrist": (48, 64), "right_wrist": (48, 64)}  # 480x640 and 240x320, scaled by 1/5
ACTIONS = [f"{side}_joint_{i}" for side in ("left", "right") for i in range(8)] + ["left_gripper", "right_gripper"]
STATES = ACTIONS[:16]
EPISODES, FRAMES = 2, 16
SHORT = ["--set=steps=5", "--set=batch_size=2", "--set=log_every=5", "--set=save_every=5", "--set=num_workers=0"]


def channel(name: str) -> dict:
    if "gripper" in name:
        return {"name": name, "unit": "dimensionless", "family": "gripper", "range": [0.0, 1.0]}
    return {"name": name, "unit": "rad", "family": "joint_position"}


@pytest.fixture(scope="module")
def robot(tmp_path_factory) -> Path:
    """The user's folder: the dataset, the prompt (``uvla prompt new``, then edited), a mixture for every stage."""
    root = tmp_path_factory.mktemp("bimanual")
    write_lerobot_dataset(root / "data" / NAME, NAME, FPS, CAMERAS, ACTIONS, STATES, EPISODES, FRAMES,
                          robot_type="bimanual")
    with _cwd(root):
        result = runner.invoke(app, ["prompt", "new", NAME])
        assert result.exit_code == 0, result.output
    prompt = root / "prompts" / f"{NAME}.yaml"
    body = yaml.safe_load(prompt.read_text())
    body.update(robot_tag="a bimanual robot", arms="dual", control_frequency_hz=FPS, chunk_size=CHUNK,
                cameras=list(CAMERAS), action_channels=[channel(a) for a in ACTIONS],
                state_channels=[channel(s) for s in STATES])
    prompt.write_text(yaml.safe_dump(body, sort_keys=False))
    (root / "mix.yaml").write_text(
        f"name: mix\ndescription: a bimanual robot\ndatasets:\n"
        f"  - {{path: data/{NAME}, embodiment: {NAME}, weight: 1.0, stages: [t2a, cpt, sft]}}\n")
    return root


def _observation(seed: int = 0, state_width: int = len(STATES)) -> dict:
    rng = np.random.default_rng(seed)
    return {"embodiment": NAME, "instruction": "pick up the cube",
            "images": {view: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for view, (h, w) in CAMERAS.items()},
            "state": rng.uniform(-1, 1, state_width)}


def _seeded(seed: int) -> torch.Tensor:
    return torch.randn((H, K), generator=torch.Generator().manual_seed(seed))


@pytest.fixture(scope="module")
def chain(robot) -> Path:
    """T2A -> CPT -> SFT, 5 steps each, with the shipped configs' warm-up (20 steps) left as it is."""
    runs = robot / "runs"
    outputs = []
    with _cwd(robot):
        for stage, init in (("t2a", None), ("cpt", "t2a"), ("sft", "cpt")):
            args = ["stage", stage, "--mixture", "mix.yaml", "--out", str(runs / stage), *SHORT]
            args += ["--init", str(runs / init)] if init else []
            args += ["--branch", "teleop"] if stage == "sft" else []
            result = runner.invoke(app, args, catch_exceptions=False)
            assert result.exit_code == 0, result.output
            outputs.append(" ".join(result.output.split()))
    for text in outputs:
        assert "warmup_steps 20 is more than steps 5: the warm-up is clamped to 5 steps" in text
        assert f"{NAME}: chunk_size {CHUNK} exceeds qwen-vla-tiny's horizon H = 16: 16 are used" in text
    return runs / "sft"


def test_prompt_and_data_check_say_the_chunk_the_model_predicts(robot):
    with _cwd(robot):
        validate = runner.invoke(app, ["prompt", "validate", f"prompts/{NAME}.yaml", "--preset", "qwen-vla-tiny"])
        render = runner.invoke(app, ["prompt", "render", "-e", NAME, "-i", "pick up the cube", "--preset", "qwen-vla-tiny"])
        check = runner.invoke(app, ["data", "check", "mix.yaml"])
        plain = runner.invoke(app, ["prompt", "render", "-e", NAME, "-i", "pick up the cube"])
    for result in (validate, render, check, plain):
        assert result.exit_code == 0, result.output
    note = (f"{NAME}: chunk_size {CHUNK} exceeds qwen-vla-tiny's horizon H = 16: 16 are used (the prompt asks "
            "for the next 16, a policy returns 16 actions per chunk)")
    assert note in " ".join(validate.output.split()) and note in " ".join(check.output.split())
    assert "Please predict the next 16 control actions" in render.stdout  # what the model is prompted with
    assert "Please predict the next 50 control actions" in plain.stdout  # the file's own number
    assert "view top <- observation.images.top (video, 128x96" in check.output
    assert "view left_wrist <- observation.images.left_wrist (video, 64x48" in check.output
    pi0 = " ".join(runner.invoke(app, ["prompt", "validate", str(robot / "prompts" / f"{NAME}.yaml"),
                                       "--preset", "pi0-tiny"]).output.split())
    assert "exceeds" not in pi0  # pi0's horizon is 50


def test_a_new_robot_trains_predicts_elsewhere_and_is_served_without_its_prompt(robot, chain, tmp_path):
    from unified_vla.policy import Policy

    elsewhere = tmp_path / "robot_pc"
    elsewhere.mkdir()
    prompt = robot / "prompts" / f"{NAME}.yaml"
    saved = prompt.read_text()
    prompt.unlink()
    log = tmp_path / "serve.log"
    process = None
    try:
        with _cwd(elsewhere), warnings.catch_warnings():
            warnings.simplefilter("error")  # no prompt on disk: nothing to warn about
            policy = Policy.from_checkpoint(chain)
            expected = policy.predict(_observation(1), noise=_seeded(7))
        assert expected.shape == (16, len(ACTIONS)) and np.isfinite(expected).all()
        assert ((expected[:, -2:] >= 0.0) & (expected[:, -2:] <= 1.0)).all()  # the grippers' declared range

        cmd = [sys.executable, "-m", "unified_vla.cli.main", "serve", str(chain), "--port", "0", "--threads", "1"]
        process = subprocess.Popen(cmd, cwd=elsewhere, stdout=subprocess.PIPE, stderr=log.open("w"), text=True)
        killer = threading.Timer(120, process.kill)
        killer.start()
        url = next((line[line.index("ws://"):].split()[0] for line in process.stdout if "ws://" in line), None)
        killer.cancel()
        assert url is not None, f"uvla serve exited ({process.wait()}) before listening:\n{log.read_text()}"
        client = WebsocketClientPolicy(url)
        meta = client.get_server_metadata()["embodiments"][NAME]
        assert meta["cameras"] == list(CAMERAS) and meta["chunk_steps"] == 16 and meta["fps"] == FPS
        assert [c["name"] for c in meta["action_channels"]] == ACTIONS
        assert [c["unit"] for c in meta["state_channels"]] == ["rad"] * len(STATES)
        reply = client.infer({**_observation(1), "seed": 7})
        assert np.array_equal(reply["actions"], expected)  # the in-process chunk, bit for bit
        with pytest.raises(RuntimeError, match=r"field 'state' has value 'float64\[7\]'.*expected shape \[16\]"):
            client.infer({**_observation(1, state_width=7), "seed": 7})
        with pytest.raises(RuntimeError, match=r"field 'observation/image' .*openpi.*images"):
            client.infer({"observation/image": _observation()["images"]["top"], "prompt": "pick up the cube"})
        assert np.array_equal(client.infer({**_observation(1), "seed": 7})["actions"], expected)  # still serving
    finally:
        prompt.write_text(saved)
        if process is not None:
            process.send_signal(signal.SIGTERM)
            assert process.wait(timeout=60) == 0, log.read_text()
    assert "unknown embodiment" not in log.read_text()


def test_an_edited_prompt_warns_once_and_never_changes_what_is_served(robot, chain):
    """Before: the metadata advertised the edited cameras and chunk, then every request was refused."""
    from test_serve import running

    from unified_vla.policy import Policy

    prompt = robot / "prompts" / f"{NAME}.yaml"
    saved = prompt.read_text()
    edited = yaml.safe_load(saved)
    edited.update(chunk_size=8, cameras=["top", "wrist"])
    lineage = json.loads(next(chain.glob("checkpoints/step_*/lineage.json")).read_text())
    try:
        prompt.write_text(yaml.safe_dump(edited, sort_keys=False))
        with _cwd(robot), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            policy = Policy.from_checkpoint(chain)
            expected = policy.predict(_observation(2), noise=_seeded(3))
            with running(Policy.from_checkpoint(chain)) as server:
                client = WebsocketClientPolicy(server.url)
                meta = client.get_server_metadata()["embodiments"][NAME]
                reply = client.infer({**_observation(2), "seed": 3})
    finally:
        prompt.write_text(saved)
    assert meta["cameras"] == lineage["embodiments"][NAME]["cameras"] == list(CAMERAS)
    assert meta["chunk_steps"] == 16 and [c["name"] for c in meta["action_channels"]] == ACTIONS
    assert np.array_equal(reply["actions"], expected)
    differs = [str(w.message) for w in caught if f"{NAME}.yaml differs" in str(w.message)]
    assert len(differs) == 2, differs  # one per loaded policy: predict's, and the server's (as predict's)
