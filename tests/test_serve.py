"""``uvla serve`` on a trained tiny checkpoint, queried with the unmodified ``openpi-client``: the
metadata, actions equal to in-process ``Policy.predict`` with the same noise, batching that changes
no reply, >= 200 malformed messages answered by field, disconnects that leak nothing, SIGTERM that
drains, the api key, and ``uvla eval --server`` scoring what the in-process evaluation scores."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch
from typer.testing import CliRunner
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from unified_vla.cli.main import app
from unified_vla.errors import ConfigError
from unified_vla.serving import protocol
from unified_vla.serving.server import PolicyServer

# the unmodified reference client; `make setup` installs it (--no-deps: it declares numpy<2). A missing
# client fails the suite rather than skipping the serving tests.
from openpi_client import msgpack_numpy
from openpi_client.websocket_client_policy import WebsocketClientPolicy

ENV = "uvla/MobileNav-v0"
BODY = "sim_base"
H, K = 16, 32  # qwen-vla-tiny's horizon x action_dim: the noise of one request


@pytest.fixture(scope="module")
def checkpoint(tiny_nav_sft) -> Path:
    """A 2-step SFT run of qwen-vla-tiny on 3 MobileNav demos (conftest's, shared by the session: read only)."""
    return tiny_nav_sft


@pytest.fixture(scope="module")
def policy(checkpoint):
    from unified_vla.policy import Policy

    return Policy.from_checkpoint(checkpoint)


def _start(checkpoint: Path, log: Path, *args: str) -> tuple[subprocess.Popen, str]:
    """``uvla serve CHECKPOINT --port 0 ...`` as a process; its URL read from the line it prints."""
    cmd = [sys.executable, "-m", "unified_vla.cli.main", "serve", str(checkpoint), "--port", "0", "--threads", "1", *args]
    process = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log.open("w"), text=True)
    killer = threading.Timer(180, process.kill)  # a server that never comes up fails the test, not the session
    killer.start()
    try:
        for line in process.stdout:
            if "ws://" in line:
                return process, line[line.index("ws://"):].split()[0]
    finally:
        killer.cancel()
    raise AssertionError(f"uvla serve exited ({process.wait()}) before listening:\n{log.read_text()}")


@pytest.fixture(scope="module")
def served(checkpoint, tmp_path_factory):
    """The module's ``uvla serve`` process: (url, its stderr log)."""
    log = tmp_path_factory.mktemp("serve-log") / "server.log"
    process, url = _start(checkpoint, log)
    yield url, log
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 0, log.read_text()


@contextmanager
def running(policy, **options):
    """A ``PolicyServer`` on its own loop in a thread (what ``uvla serve`` runs, minus the process)."""
    server = PolicyServer(policy, port=0, **options)
    ready, box = threading.Event(), {}

    async def main():
        box["loop"], box["stop"] = asyncio.get_running_loop(), asyncio.Event()
        await server.run(lambda url: ready.set(), box["stop"])

    thread = threading.Thread(target=asyncio.run, args=(main(),), daemon=True)
    thread.start()
    assert ready.wait(60), "the server did not start"
    try:
        yield server
    finally:
        box["loop"].call_soon_threadsafe(box["stop"].set)
        thread.join(60)


def observation(instruction: str = "go to the red door", seed: int | None = None, rng_seed: int = 0) -> dict:
    rng = np.random.default_rng(rng_seed)
    obs = {"embodiment": BODY, "instruction": instruction,
           "images": {"ego": rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)},
           "state": rng.normal(size=3)}
    if seed is not None:
        obs["seed"] = seed
    return obs


def seeded_noise(seed: int) -> torch.Tensor:
    """What the server draws for a request with ``seed`` (docs/serving.md): ``[H, K]``."""
    return torch.randn((H, K), generator=torch.Generator().manual_seed(seed))


def in_process(policy, obs: dict) -> np.ndarray:
    fields = {k: v for k, v in obs.items() if k != "seed"}
    return policy.predict({**fields, "dataset": "nav"}, noise=seeded_noise(obs["seed"]))


def stats(server: PolicyServer) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/stats", timeout=10) as reply:
        return json.loads(reply.read())


def wait_for(condition, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.02)
    return condition()


# ---- the wire --------------------------------------------------------------------------------------
def test_frames_are_byte_for_byte_openpi_msgpack_numpy():
    obs = {**observation(seed=1), "noise": np.ones((H, K), np.float32), "scalar": np.float32(2.5), "n": [1, "a"]}
    assert protocol.packb(obs) == msgpack_numpy.packb(obs)
    back = protocol.unpackb(msgpack_numpy.packb(obs))
    assert np.array_equal(back["images"]["ego"], obs["images"]["ego"]) and back["scalar"] == np.float32(2.5)
    assert back["noise"].dtype == np.float32 and back["n"] == [1, "a"]


def test_openpi_client_reads_metadata_and_gets_the_in_process_actions(served, policy, checkpoint):
    from unified_vla.training.checkpoint import load_checkpoint
    from unified_vla.training.lineage import lineage_digest

    url, log = served
    client = WebsocketClientPolicy(url)
    meta = client.get_server_metadata()
    body = meta["embodiments"][BODY]
    assert (meta["preset"], meta["stage"], meta["horizon"], meta["action_dim"]) == ("qwen-vla-tiny", "sft", H, K)
    assert meta["lineage_sha256"] == lineage_digest(load_checkpoint(checkpoint, training_state=False)[0].lineage.to_json())
    assert body["cameras"] == ["ego"] and body["chunk_steps"] == 8 and body["fps"] == 4
    assert [c["name"] for c in body["action_channels"]] == ["dx", "dy", "dtheta"]
    assert body["action_channels"][2]["unit"] == "rad" and body["default_dataset"] == "nav"

    first, other = observation(seed=7), observation(seed=8)
    reply = client.infer(first)
    assert reply["actions"].shape == (8, 3) and reply["dataset"] == "nav"
    assert reply["server_timing"]["infer_ms"] > 0
    assert np.array_equal(reply["actions"], in_process(policy, first))
    assert np.array_equal(client.infer(other)["actions"], in_process(policy, other))
    assert not np.allclose(in_process(policy, first), in_process(policy, other))  # the noise matters: not vacuous
    explicit = {k: v for k, v in first.items() if k != "seed"} | {"noise": seeded_noise(7).numpy()}
    assert np.array_equal(client.infer(explicit)["actions"], reply["actions"])
    assert "prev_total_ms" in client.infer(first)["server_timing"]


# ---- malformed requests ---------------------------------------------------------------------------
def _ndarray_map(dtype: str, shape, data: bytes) -> dict:
    return {b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": shape}


def malformed_requests(count: int = 240):
    """(frame, field the error must name): every way a request can be wrong, with varied values."""
    rng = np.random.default_rng(0)
    good = observation()
    pack = protocol.packb

    def without(key):
        return {k: v for k, v in good.items() if k != key}

    def image(shape, dtype=np.uint8):
        return {"ego": np.zeros(shape, dtype)}

    makers = [
        lambda: (rng.bytes(int(rng.integers(1, 40))) + b"\xc1", "message"),  # 0xc1: never valid msgpack
        lambda: (pack(good)[: int(rng.integers(1, 200))], "message"),        # truncated
        lambda: (pack(good) + pack(int(rng.integers(9))), "message"),        # trailing data
        lambda: ("a text frame " + str(rng.integers(99)), "message"),
        lambda: (pack([1, 2, int(rng.integers(9))]), "message"),
        lambda: (pack(str(rng.integers(99))), "message"),
        lambda: (pack(None), "message"),
        lambda: (pack({**without("images"), "images": {"ego": _ndarray_map("|O", [2], b"\0" * 16)}}), "message"),
        lambda: (pack({**without("images"), "images": {"ego": _ndarray_map("|u1", [99, 99, 3], b"\0" * 9)}}), "message"),
        lambda: (msgpack.packb({1: 2}), "message"),
        lambda: (pack(without("embodiment")), "embodiment"),
        lambda: (pack(without("instruction")), "instruction"),
        lambda: (pack(without("state")), "state"),
        lambda: (pack({**good, "instrution": "go"}), "instrution"),
        lambda: (pack({**good, "prompt": "go to the door"}), "prompt"),
        lambda: (pack({**good, "embodiment": "sim_bse" + str(rng.integers(9))}), "embodiment"),
        lambda: (pack({**good, "embodiment": "sim_arm"}), "embodiment"),  # real, but not what this checkpoint serves
        lambda: (pack({**good, "embodiment": int(rng.integers(9))}), "embodiment"),
        lambda: (pack({**good, "instruction": int(rng.integers(9))}), "instruction"),
        lambda: (pack({**good, "instruction": " " * int(rng.integers(0, 3))}), "instruction"),
        lambda: (pack({**good, "instruction": "x" * 3000}), "instruction"),
        lambda: (pack({**good, "images": [1, 2]}), "images"),
        lambda: (pack({**good, "images": {"cam_wrist": good["images"]["ego"]}}), "images"),
        lambda: (pack({**good, "images": image((48, 64, 3), np.float32)}), "images.ego"),
        lambda: (pack({**good, "images": image((48, 64, 3), np.int16)}), "images.ego"),
        lambda: (pack({**good, "images": image((48, int(rng.integers(1, 64))))}), "images.ego"),
        lambda: (pack({**good, "images": image((8, 8, int(rng.choice([1, 2, 4]))))}), "images.ego"),
        lambda: (pack({**good, "images": image((0, 8, 3))}), "images.ego"),
        lambda: (pack({**good, "images": image((5000, 1, 3))}), "images.ego"),
        lambda: (pack({**good, "images": image((2, 8, 8, 3))}), "images.ego"),
        lambda: (pack({**good, "images": {"ego": [[1, 2, 3]]}}), "images.ego"),
        lambda: (pack({**good, "state": np.where(rng.random(3) < 0.5, np.nan, 0.0) + [np.nan, 0, 0]}), "state"),
        lambda: (pack({**good, "state": np.array([0.0, np.inf * rng.choice([-1, 1]), 0.0])}), "state"),
        lambda: (pack({**good, "state": rng.normal(size=int(rng.choice([0, 1, 2, 4, 7])))}), "state"),
        lambda: (pack({**good, "state": rng.normal(size=(3, 1))}), "state"),
        lambda: (pack({**good, "state": "0 0 0"}), "state"),
        lambda: (pack({**good, "state": [0.0, "a", 1.0]}), "state"),
        lambda: (pack({**good, "state": np.array([True, False, True])}), "state"),
        lambda: (pack({**good, "dataset": "nav" + str(rng.integers(1, 9))}), "dataset"),
        lambda: (pack({**good, "dataset": 3}), "dataset"),
        lambda: (pack({**good, "noise": rng.normal(size=(H, int(rng.integers(1, K)))).astype(np.float32)}), "noise"),
        lambda: (pack({**good, "noise": np.full((H, K), np.nan, np.float32)}), "noise"),
        lambda: (pack({**good, "noise": np.zeros((H, K), np.int64)}), "noise"),
        lambda: (pack({**good, "seed": -int(rng.integers(1, 99))}), "seed"),
        lambda: (pack({**good, "seed": float(rng.random())}), "seed"),
        lambda: (pack({**good, "seed": True}), "seed"),
        lambda: (pack({**good, "seed": 1, "noise": np.zeros((H, K), np.float32)}), "seed"),
        # within the old limits, but each stalled the server or came back as NaN (issue 38; tests/test_serve_limits.py)
        lambda: (pack({**good, "instruction": "\U0001F600" * int(rng.integers(501, 2001))}), "instruction"),  # > 2000 bytes
        lambda: (pack({**good, "instruction": "x" * int(rng.integers(129, 2001))}), "instruction"),  # > 128 tokens
        lambda: (pack({**good, "instruction": "go <|image_pad|> to the door"}), "instruction"),
        lambda: (pack({**good, "noise": np.full((H, K), 1e300)}), "noise"),
        lambda: (pack({**good, "noise": np.full((H, K), float(rng.choice([1e30, -1e3])), np.float32)}), "noise"),
        lambda: (pack({**good, "state": np.array([1e300, 0.0, 0.0])}), "state"),
        lambda: (pack({**good, "images": image((int(rng.integers(641, 700)), 8, 3))}), "images.ego"),
        lambda: (msgpack.packb({f"k{i}": i for i in range(int(rng.integers(15, 5000)))}), "message"),
    ]
    for i in range(count):
        yield makers[i % len(makers)]()


def test_malformed_messages_are_answered_by_field_and_the_server_keeps_serving(served, policy):
    url, log = served
    cases = list(malformed_requests())
    assert len(cases) >= 200 and len({field for _, field in cases}) == 11
    with connect(url, max_size=None) as ws:
        ws.recv()  # the metadata
        for frame, field in cases:
            ws.send(frame)
            reply = ws.recv(timeout=30)
            assert isinstance(reply, str), f"a malformed request ({field}) was answered with actions"
            error = json.loads(reply)
            assert error["field"] == field, (field, error)
            assert f"field '{field}' has value" in error["message"] and "value" in error
        good = observation(seed=3)
        ws.send(protocol.packb(good))
        assert np.array_equal(protocol.unpackb(ws.recv(timeout=30))["actions"], in_process(policy, good))
    with pytest.raises(RuntimeError, match=r"field 'images\.ego' has value 'uint8\[48, 64\]'"):  # what openpi users see
        WebsocketClientPolicy(url).infer({**good, "images": {"ego": np.zeros((48, 64), np.uint8)}})
    text = log.read_text()
    assert "Traceback" not in text and "ERROR" not in text
    assert text.count("refused a request") >= len(cases)


# ---- batching ---------------------------------------------------------------------------------------
def test_concurrent_clients_are_batched_and_each_gets_its_one_at_a_time_actions(policy):
    requests = [observation(f"go to the {colour} door", seed=i, rng_seed=i)
                for i, colour in enumerate(["red", "blue", "green", "yellow door by the big window and"])]
    with running(policy, batch_window_ms=2000) as server:  # a long window: all four surely meet
        clients = [WebsocketClientPolicy(server.url) for _ in requests]
        with ThreadPoolExecutor(len(requests)) as pool:
            replies = list(pool.map(lambda pair: pair[0].infer(pair[1]), zip(clients, requests)))
    assert [r["server_timing"]["batch_size"] for r in replies] == [4, 4, 4, 4]
    for obs, reply in zip(requests, replies):
        assert np.array_equal(reply["actions"], in_process(policy, obs))  # bit for bit


def test_a_lone_client_does_not_wait_for_the_batch_window(policy):
    with running(policy, batch_window_ms=5000) as server:
        client = WebsocketClientPolicy(server.url)
        start = time.monotonic()
        reply = client.infer(observation(seed=1))
        assert time.monotonic() - start < 4 and reply["server_timing"]["queue_ms"] < 1000


# ---- disconnects, SIGTERM, the api key --------------------------------------------------------------
class SlowPolicy:
    """The policy, 0.5 s slower per batch: a client can leave while its request is being computed."""

    def __init__(self, policy):
        self._policy = policy
        self.model, self.processor, self.lineage = policy.model, policy.processor, policy.lineage

    def predict_batch(self, observations, noise=None):
        time.sleep(0.5)
        return self._policy.predict_batch(observations, noise)


def test_a_client_leaving_mid_request_leaks_nothing(policy):
    with running(SlowPolicy(policy), batch_window_ms=300) as server:
        idle = stats(server)
        stay = WebsocketClientPolicy(server.url)
        # left while its request waited for a batch partner (dropped), then while it was computed
        for pause in (0.05, 0.4):
            leaving = connect(server.url, max_size=None)
            leaving.recv()
            leaving.send(protocol.packb(observation(seed=5)))
            time.sleep(pause)
            leaving.close()
        assert wait_for(lambda: stats(server)["pending"] == 0 and stats(server)["connections"] == 1)
        assert np.array_equal(stay.infer(observation(seed=6))["actions"], in_process(policy, observation(seed=6)))
        stay._ws.close()
        assert wait_for(lambda: stats(server)["connections"] == 0)
        after = stats(server)
    assert after["pending"] == after["queued"] == 0 and after["tasks"] == idle["tasks"]
    assert after["answered"] == 1 and after["dropped"] >= 1


def test_sigterm_answers_the_request_in_flight_then_exits(policy, caplog):
    """The real signal, delivered to this process while ``serve_forever`` runs in its main thread (as in
    ``uvla serve``; the module's server process is stopped the same way and must exit 0)."""
    server = PolicyServer(policy, port=0, batch_window_ms=1500)  # two clients: the window stays open
    outcome = {}

    def robot(url: str) -> None:
        waiting, bystander = WebsocketClientPolicy(url), WebsocketClientPolicy(url)
        with ThreadPoolExecutor(1) as pool:
            reply = pool.submit(waiting.infer, observation(seed=9))
            outcome["pending"] = wait_for(lambda: stats(server)["pending"] == 1)
            os.kill(os.getpid(), signal.SIGTERM)
            outcome["actions"] = reply.result(timeout=30)["actions"]
        try:
            bystander._ws.recv(timeout=10)
        except ConnectionClosed as closed:
            outcome["close_code"] = closed.rcvd.code

    threads = []

    def ready(url: str) -> None:
        threads.append(threading.Thread(target=robot, args=(url,), daemon=True))
        threads[0].start()

    with caplog.at_level("INFO", logger="uvla.serve"):
        server.serve_forever(ready)  # returns once drained
    threads[0].join(30)
    assert outcome["pending"] and outcome["close_code"] == 1001
    assert np.array_equal(outcome["actions"], in_process(policy, observation(seed=9)))
    assert server.stats()["answered"] == 1 and server.stats()["pending"] == 0
    assert "draining: 1 pending request(s)" in caplog.text


def _get(url: str, path: str) -> str:
    with urllib.request.urlopen(url.replace("ws://", "http://") + path, timeout=10) as reply:
        return reply.read().decode()


def test_api_key_is_checked_on_connect(policy):
    with running(policy, api_key="s3cret") as server:
        assert WebsocketClientPolicy(server.url, api_key="s3cret").infer(observation(seed=1))["actions"].shape == (8, 3)
        for key in (None, "wrong"):
            with pytest.raises(InvalidStatus, match="401"):
                WebsocketClientPolicy(server.url, api_key=key)
        assert _get(server.url, "/healthz") == "OK\n"


# ---- closed loop through the server -----------------------------------------------------------------
def test_eval_through_the_server_scores_what_in_process_eval_scores(served, checkpoint, tmp_path):
    url, _ = served
    runner = CliRunner()
    local, remote = tmp_path / "local.json", tmp_path / "remote.json"
    for out, extra in ((local, []), (remote, ["--server", url])):
        result = runner.invoke(app, ["eval", str(checkpoint), "--env", ENV, "--episodes", "2", "--out", str(out), *extra])
        assert result.exit_code == 0, result.output
    here, there = json.loads(local.read_text()), json.loads(remote.read_text())
    assert there["server"] == url and there["success_rate"] == here["success_rate"]
    assert [(r["seed"], r["success"], r["decisions"], r.get("distance")) for r in there["records"]] == \
        [(r["seed"], r["success"], r["decisions"], r.get("distance")) for r in here["records"]]


def test_eval_refuses_a_server_of_another_checkpoint(served, checkpoint, tmp_path):
    """Results of the served checkpoint must not be filed under another one: here its copy, retrained
    in name only (one lineage field changed)."""
    import shutil

    from unified_vla.training.checkpoint import resolve_checkpoint

    url, _ = served
    other = tmp_path / "other"
    shutil.copytree(resolve_checkpoint(checkpoint), other)
    lineage = json.loads((other / "lineage.json").read_text())
    (other / "lineage.json").write_text(json.dumps({**lineage, "created_utc": "2000-01-01T00:00:00+00:00"}))
    result = CliRunner().invoke(app, ["eval", str(other), "--env", ENV, "--server", url])
    assert result.exit_code == 2
    assert "serves a checkpoint with lineage sha256" in result.output


def test_the_example_client_drives_the_server(served):
    """examples/serve_client.py as a robot would run it (openpi-client only): metadata, chunks, units."""
    url, _ = served
    port = url.rsplit(":", 1)[1]
    example = Path(__file__).resolve().parents[1] / "examples" / "serve_client.py"
    result = subprocess.run([sys.executable, str(example), "--port", port, "--decisions", "2"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("qwen-vla-tiny (sft, step 2, lineage ") and "8 actions per chunk at 4.0 Hz" in lines[0]
    assert [line.split(":")[0] for line in lines if line.startswith("decision")] == ["decision 0", "decision 1"]
    assert sum("dtheta=" in line and " rad" in line for line in lines) == 2 * 4  # --execute-steps 4 per decision


def test_serve_refuses_bad_options_in_one_line(checkpoint, tmp_path):
    runner = CliRunner()
    for args, field in ((["serve", str(tmp_path / "nothing")], "checkpoint"),
                        (["serve", str(checkpoint), "--dataset", "nva"], "--dataset"),
                        (["serve", str(checkpoint), "--batch-window-ms", "-1"], "--batch-window-ms"),
                        (["serve", str(checkpoint), "--num-steps", "0"], "--num-steps")):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, result.output
        assert f"field '{field}' has value" in result.output and "Traceback" not in result.output


def test_remote_policy_batches_over_its_connections_and_reraises_refusals(policy):
    """What ``uvla eval --server --num-envs 3`` does per step: 3 observations on 3 connections, one batch,
    the noise drawn here as ``Policy.predict_batch`` draws it; a refusal is the server's ConfigError and
    leaves no stale reply behind."""
    from unified_vla.errors import ConfigError
    from unified_vla.serving.client import RemotePolicy

    observations = [{k: v for k, v in observation(f"go to door {i}", rng_seed=i).items()} | {"dataset": "nav"}
                    for i in range(3)]
    torch.manual_seed(11)
    expected = policy.predict_batch(observations)
    with running(policy, batch_window_ms=2000) as server, RemotePolicy(server.url) as remote:
        assert remote.processor.chunk_steps(type("Body", (), {"name": BODY})) == 8
        torch.manual_seed(11)
        got = remote.predict_batch(observations)
        assert server.stats()["batches"] == 1
        broken = [observations[0], {**observations[1], "state": np.array([0.0, np.nan, 0.0])}, observations[2]]
        with pytest.raises(ConfigError, match=r"server ws://.*field 'state' has value \[0.0, nan, 0.0\]"):
            remote.predict_batch(broken)
        torch.manual_seed(11)
        again = remote.predict_batch(observations)
    for a, b, c in zip(expected, got, again):
        assert np.array_equal(a, b) and np.array_equal(a, c)


def _steered(policy):
    """The module's policy with an RL ``actor: noise`` attached (a mean away from 0), as load_policy attaches one."""
    import copy

    from unified_vla.rl.noise_actor import noise_actor_for

    steered = copy.copy(policy)
    actor = noise_actor_for(policy.model, hidden_width=8, init_std=0.5)
    with torch.no_grad():
        actor.net[-1].bias.fill_(0.7)
    steered.noise_actor = actor.eval()
    return steered


def test_predict_batch_turns_eps_into_the_noise_through_an_rl_noise_actor(policy):
    steered, obs = _steered(policy), [observation(rng_seed=3)]
    eps = seeded_noise(11)[None]  # [1, H, K]
    assert np.allclose(steered.predict_batch(obs, eps=eps)[0], steered.predict_batch(obs, noise=0.7 + 0.5 * eps)[0],
                       atol=1e-5)
    assert np.array_equal(policy.predict_batch(obs, eps=eps)[0], policy.predict_batch(obs, noise=eps)[0])  # no actor
    with pytest.raises(ConfigError, match="not both"):
        policy.predict_batch(obs, noise=eps, eps=eps)


def test_a_served_noise_actor_steers_seeded_requests_and_replays_sent_noise(policy):
    """Before, the server passed every request's draw as the noise itself: a served ``actor: noise`` checkpoint
    answered as its SFT parent. A ``seed`` is now the actor's ``eps``; a sent ``noise`` is still replayed exactly."""
    steered = _steered(policy)
    seeded, sent = observation(seed=11, rng_seed=5), {**observation(rng_seed=6), "noise": seeded_noise(12).numpy()}
    with running(steered, batch_window_ms=1500) as server:
        one, two = WebsocketClientPolicy(server.url), WebsocketClientPolicy(server.url)
        replies = {}
        threads = [threading.Thread(target=lambda c, o, k: replies.__setitem__(k, c.infer(o)["actions"]), args=a)
                   for a in ((one, seeded, "seeded"), (two, sent, "sent"))]  # one batch holding both kinds
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    plain = {k: v for k, v in seeded.items() if k != "seed"}
    assert np.allclose(replies["seeded"], steered.predict_batch([plain], eps=seeded_noise(11)[None])[0], atol=1e-5)
    assert not np.allclose(replies["seeded"], policy.predict_batch([plain], noise=seeded_noise(11)[None])[0], atol=1e-3)
    unsent = {k: v for k, v in sent.items() if k != "noise"}
    assert np.allclose(replies["sent"], steered.predict_batch([unsent], noise=seeded_noise(12)[None])[0], atol=1e-5)
