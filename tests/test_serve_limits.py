"""``uvla serve`` against requests that are well-formed but hostile (issue 38, items 4 and 5): noise that
overflows float32 or is no normal draw, actions that came out non-finite, instructions small in
characters but huge in bytes or tokens, control tokens inside an instruction, msgpack frames of one
giant map or array, frames bigger than any valid request -- each refused with an error naming the
field, without the memory or the time it would have cost -- and the stall test: while one client
sends the slowest request the limits still admit, another's p99 latency stays within a small factor
of its idle p99. Also ``uvla serve`` on a port in use or an impossible host: one line, no traceback."""

from __future__ import annotations

import json
import socket
import threading
import time
import tracemalloc
from contextlib import contextmanager

import msgpack
import numpy as np
import pytest
from test_serve import H, K, in_process, observation, running
from typer.testing import CliRunner
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from unified_vla.cli.main import app
from unified_vla.serving import protocol


@pytest.fixture(scope="module")
def policy(tiny_nav_sft):
    """The policy of conftest's tiny MobileNav SFT run (shared by the session: read only)."""
    from unified_vla.policy import Policy

    return Policy.from_checkpoint(tiny_nav_sft)


@pytest.fixture(scope="module")
def server(policy):
    """One in-process server for the module's refusal tests (each test opens its own connections)."""
    with running(policy) as served:
        yield served


@contextmanager
def client(server):
    """A raw websocket client (no size limit of its own), past the metadata frame."""
    with connect(server.url, max_size=None, compression=None) as ws:
        ws.metadata = protocol.unpackb(ws.recv(timeout=30))
        yield ws


def ask(ws, request) -> dict:
    """One request (an observation dict or a raw frame) -> the decoded reply; an error as its JSON dict."""
    ws.send(request if isinstance(request, (bytes, str)) else protocol.packb(request))
    reply = ws.recv(timeout=120)
    return json.loads(reply) if isinstance(reply, str) else protocol.unpackb(reply)


def refused(reply: dict, field: str) -> dict:
    assert "actions" not in reply, f"served actions {np.asarray(reply['actions'])[0]} where '{field}' should be refused"
    assert reply["field"] == field, reply
    assert f"field '{field}' has value" in reply["message"] and "\n" not in reply["message"]
    return reply


# ---- item 4: the noise, and never a non-finite action --------------------------------------------------
def _one_cell(value: float, dtype=np.float32) -> np.ndarray:
    noise = np.random.default_rng(0).standard_normal((H, K)).astype(dtype)
    noise[3, 5] = value
    return noise


@pytest.mark.parametrize("noise", [
    np.full((H, K), 1e300),                     # finite as float64, inf as float32: all-NaN actions before
    np.full((H, K), 1e30, np.float32),          # finite as float32, overflows inside the flow
    _one_cell(-1e6),                            # finite actions, but no standard-normal draw
    _one_cell(100.5, np.float64),
], ids=["1e300-f64", "1e30-f32", "-1e6-one-cell", "100.5-one-cell"])
def test_noise_beyond_a_normal_draw_is_refused_by_field(server, noise):
    with client(server) as ws:
        reply = refused(ask(ws, {**observation(), "noise": noise}), "noise")
        assert "100" in reply["allowed"]  # the documented bound is in the message
        within = ask(ws, {**observation(), "noise": _one_cell(-100.0)})  # at the bound: served, and finite
    assert np.isfinite(within["actions"]).all()


class PoisonPolicy:
    """The policy, except that an observation whose instruction is "poison" gets an all-NaN chunk: a model
    fault that no input check could have caught."""

    def __init__(self, policy):
        self._policy = policy
        self.model, self.processor, self.lineage = policy.model, policy.processor, policy.lineage

    def predict_batch(self, observations, noise=None):
        chunks = self._policy.predict_batch(observations, noise)
        return [np.full_like(c, np.nan) if o["instruction"] == "poison" else c for o, c in zip(observations, chunks)]


def test_non_finite_actions_are_never_served_and_spare_the_batch(policy):
    good = observation(seed=4)
    # both requests queued within the window: one batch
    with running(PoisonPolicy(policy), batch_window_ms=2000) as poisoned, client(poisoned) as a, client(poisoned) as b:
        a.send(protocol.packb({**observation(seed=3), "instruction": "poison"}))
        b.send(protocol.packb(good))
        bad, fine = json.loads(a.recv(timeout=60)), protocol.unpackb(b.recv(timeout=60))
        assert fine["server_timing"]["batch_size"] == 2
    refused(bad, "actions")
    assert np.array_equal(fine["actions"], in_process(policy, good))


# ---- item 5: instructions bounded by bytes and tokens, not only characters --------------------------------
@pytest.mark.parametrize("instruction, numbers", [
    ("\U0001F600" * 2000, ("8000", "2000")),  # 2000 characters, 8000 UTF-8 bytes: 11.8 s of prefill before
    ("中" * 2000, ("6000", "2000")),
    ("x" * 2000, ("2000", "128")),            # 2000 bytes, 2000 tokens
    ("x" * 129, ("129", "128")),
], ids=["emoji", "cjk", "ascii-2000", "one-token-over"])
def test_instruction_is_limited_by_bytes_and_tokens(server, instruction, numbers):
    with client(server) as ws:
        reply = refused(ask(ws, {**observation(), "instruction": instruction}), "instruction")
        assert all(n in reply["allowed"] for n in numbers), reply["allowed"]  # its count and the limit
        assert ask(ws, {**observation(seed=1), "instruction": "x" * 128})["actions"].shape == (8, 3)  # at the limit


@pytest.mark.parametrize("token", ["<|image_pad|>", "<|vision_start|>", "<|endoftext|>", "<|tag_start|>", "<|pad|>"])
def test_an_instruction_holding_a_control_token_never_reaches_the_model(server, token):
    with client(server) as ws:
        reply = refused(ask(ws, {**observation(), "instruction": f"go to the {token} red door"}), "instruction")
        assert token in reply["message"]
        assert ask(ws, observation(seed=2))["actions"].shape == (8, 3)  # the connection goes on


def test_metadata_states_the_limits(server):
    with client(server) as ws:
        limits = ws.metadata["limits"]
    assert limits["max_instruction_bytes"] == 2000 and limits["max_instruction_tokens"] == 128
    assert limits["max_noise_abs"] == 100.0
    assert limits["max_image_side"] == 10 * ws.metadata["image_size"] == 640  # qwen-vla-tiny sees 64 x 64
    assert limits["max_message_bytes"] < 4 * 2**20  # one 640 x 640 view (1.2 MB) and change


# ---- item 5: frames decoded within limits sized from the metadata -----------------------------------------
def _python_peak(send) -> int:
    """Peak bytes Python allocated (in every thread, the server's included) while ``send`` ran."""
    tracemalloc.start()
    try:
        send()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("name, frame", [
    # one map of 150k string keys (~1.3 MB): a 62.9 MiB one cost 4.6 GB and stalled everyone for 31 s
    ("map", msgpack.packb({f"k{i}": 0 for i in range(150_000)})),
    # a "state" of 600k numbers (600 kB on the wire): a list and an array of 600k before the shape check
    ("array", msgpack.packb({**{k: v for k, v in observation().items() if k not in ("images", "state")},
                             "state": [0] * 600_000})),
], ids=["huge-map", "huge-array"])
def test_a_frame_of_one_giant_container_is_refused_before_it_is_built(server, name, frame):
    with client(server) as ws:
        box = {}
        peak = _python_peak(lambda: box.setdefault("reply", ask(ws, frame)))
        reply = refused(box["reply"], "message")
        assert f"max_{name}_len" in reply["message"]
        assert peak < 3 * len(frame) + 2**20, f"{peak / 2**20:.1f} MiB allocated for a {len(frame) / 2**20:.1f} MiB frame"
        assert ask(ws, observation(seed=5))["actions"].shape == (8, 3)


def test_nested_containers_are_bounded_too(server):
    deep = [[[0] * 60 for _ in range(60)] for _ in range(60)]  # 3661 lists of 60: small on the wire
    with client(server) as ws:
        reply = refused(ask(ws, protocol.packb({**observation(), "images": {"ego": deep}})), "message")
    assert "maps and arrays" in reply["message"]


def test_a_frame_bigger_than_any_valid_request_closes_only_its_connection(server):
    big = {**observation(), "images": {"ego": np.zeros((1200, 1200, 3), np.uint8)}}  # 4.3 MB: over every limit
    with client(server) as other, client(server) as ws:
        ws.send(protocol.packb(big))
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=60)
        assert closed.value.rcvd.code == 1009  # message too big
        assert ask(other, observation(seed=6))["actions"].shape == (8, 3)


def test_a_view_larger_than_ten_times_the_model_input_is_refused_by_field(server):
    with client(server) as ws:
        reply = refused(ask(ws, {**observation(), "images": {"ego": np.zeros((480, 641, 3), np.uint8)}}), "images.ego")
        assert "640" in reply["allowed"]
        assert ask(ws, {**observation(seed=7), "images": {"ego": np.zeros((480, 640, 3), np.uint8)}})["actions"].shape == (8, 3)


# ---- item 5: one request does not stall another's reply ------------------------------------------------------
STALL_FACTOR = 3.0


def _latencies(ws, count: int, deadline: float, first: int = 0) -> list[float]:
    out = []
    for i in range(first, first + count):
        if time.monotonic() > deadline:
            break
        start = time.monotonic()
        reply = ask(ws, observation(seed=i, rng_seed=i))
        out.append(time.monotonic() - start)
        assert reply["actions"].shape == (8, 3)
    return out


def slowest_admitted(metadata: dict) -> bytes:
    """The slowest request the server's stated limits admit: an instruction of the most tokens and a view
    of the largest side (the prefill and the resize are what a request's content can make cost more).
    A server stating no limits is held to the ones it documented: 2000 characters (emoji: 4 bytes and 4
    tokens each) and 4096-pixel sides."""
    limits = metadata.get("limits", {})
    side = min(limits.get("max_image_side", 4096), 4096)
    tokens = limits.get("max_instruction_tokens")
    instruction = "\U0001F600" * 2000 if tokens is None else "x" * tokens  # one token per "x" (shipped tokenizer)
    image = np.random.default_rng(1).integers(0, 256, (side, side, 3), dtype=np.uint8)
    return protocol.packb({**observation(seed=0), "instruction": instruction, "images": {"ego": image}})


def _flood(ws, frame: bytes, stop: threading.Event, latencies: list[float], errors: list[dict]) -> None:
    """Client A: ``frame`` back to back until ``stop``; a refusal ends it (and fails the test)."""
    while not stop.is_set():
        start = time.monotonic()
        reply = ask(ws, frame)
        if "actions" not in reply:
            errors.append(reply)
            return
        latencies.append(time.monotonic() - start)


def test_the_slowest_request_inside_the_limits_does_not_stall_another_client(policy):
    """Client A sends the slowest admitted request back to back; client B's p99 latency beside it stays
    within STALL_FACTOR of its idle p99 (before the limits: 2000 emoji made B wait 10.4 s). Not 1x: the two
    share one model thread, so B may wait out one of A's batches (~1.3x B's own cost) and then share a batch
    with A's next request (padded to A's length: ~1.7x), so ~3x at worst on a quiet CPU (measured: 1.3-1.7x). The
    idle and the loaded rounds alternate, so a neighbour's load on the shared CPU falls on both; latencies
    of one run are compared with each other, never with a wall-clock constant."""
    idle, loaded, slow = [], [], []
    with running(policy) as served, client(served) as b:
        frame = slowest_admitted(b.metadata)
        _latencies(b, 5, time.monotonic() + 60)  # warm up
        for round_ in range(4):
            idle += _latencies(b, 15, time.monotonic() + 60, 100 * round_)  # alone (an idle A would hold B's window open)
            stop, errors = threading.Event(), []
            with connect(served.url, max_size=None, compression=None) as a:
                a.recv(timeout=30)
                thread = threading.Thread(target=_flood, args=(a, frame, stop, slow, errors), daemon=True)
                thread.start()
                try:
                    while len(slow) <= 2 * round_ and not errors and thread.is_alive():
                        time.sleep(0.005)  # A is flooding: one of its replies is in, the next request on its way
                    loaded += _latencies(b, 15, time.monotonic() + 5, 100 * round_ + 50)
                finally:
                    stop.set()
                    thread.join(120)
            assert not errors, f"the slow request is not inside the limits: {errors[0]['message']}"
    idle_p99, loaded_p99 = np.percentile(idle, 99), np.percentile(loaded, 99)
    print(f"slow request: median {np.median(slow) * 1000:.0f} ms over {len(slow)}; B idle p50 / p99 "
          f"{np.median(idle) * 1000:.0f} / {idle_p99 * 1000:.0f} ms, beside it {np.median(loaded) * 1000:.0f} / "
          f"{loaded_p99 * 1000:.0f} ms: p99 {loaded_p99 / idle_p99:.2f}x ({len(idle)} / {len(loaded)} requests)")
    print(f"stall ratio {loaded_p99 / idle_p99:.2f} (idle p99 {idle_p99 * 1000:.0f} ms)")
    assert loaded_p99 <= STALL_FACTOR * idle_p99, (
        f"B's p99 went from {idle_p99 * 1000:.0f} ms idle to {loaded_p99 * 1000:.0f} ms beside the slow client")


# ---- the CLI: a port in use, a host that is no address ---------------------------------------------------
def test_serve_on_a_busy_port_or_an_impossible_host_says_so_in_one_line(tiny_nav_sft):
    runner = CliRunner()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        for args, field in ((["--port", str(port)], "--port"), (["--host", "999.1.1.1", "--port", "0"], "--host")):
            result = runner.invoke(app, ["serve", str(tiny_nav_sft), "--threads", "1", *args])
            assert result.exit_code == 2, result.output
            assert f"field '{field}' has value" in result.output and "Traceback" not in result.output
            assert result.output.count("error:") == 1, result.output
