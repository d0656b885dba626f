"""The policy server behind ``uvla serve``: openpi's websocket protocol over one ``Policy``.

    server = PolicyServer(Policy.from_checkpoint("runs/sft"), port=8000)
    server.serve_forever()          # until SIGTERM / SIGINT: in-flight requests answered, then exit

One asyncio loop owns the sockets; one worker thread owns the model. Each connection is a
request / reply loop (the openpi client sends one observation and waits for its actions), so
concurrency comes from many connections: requests that arrive within ``batch_window_ms`` of the
first one waiting are run as one ``Policy.predict_batch`` call. The window closes early once every
open connection has a request queued -- one client never waits for a batch partner that cannot
come, so batching costs a lone robot nothing. Each request carries (or is given) its own noise
row, so its actions do not depend on what it was batched with (tested bit for bit).

What is served is the checkpoint's: each embodiment's cameras, channels, units and chunk come from the
prompts its lineage stores (``stored_embodiment``), as ``Policy.predict`` uses them, so the server runs
where the prompt file is gone and an edited file on disk changes nothing it advertises or accepts.

Robustness: a request is checked field by field before it joins a batch (``protocol.validate_request``,
whose observation check is ``Policy.predict``'s own ``check_observation``); a malformed one is answered
with an error naming the field and the value and that connection goes on. A batch that still fails is re-run one request at a time, so only the culprit gets the error; a
chunk that came out non-finite is refused (field ``actions``), never sent.

Fairness: the loop only moves frames. Decoding and checking a request (its instruction tokenised to
count its tokens) run in a thread (``asyncio.to_thread``), predicting in the model's thread, so no
request blocks the loop, hence another client's reply; and the limits (``protocol.RequestLimits``,
``decoder_limits``, the websocket frame size: sized from the metadata) keep any request that is
admitted within about one normal request's cost, so waiting for one batch ahead is all a client pays
for sharing the model (tests/test_serve_limits.py: while one client sends the slowest admitted
request back to back, another's p99 stays within 3x of its idle p99: it may wait out one of that
client's batches, then share the next; measured 1.3-1.7x on 2 shared CPU cores).
A client gone before its batch runs is dropped from it; one gone before its reply is sent just
loses the reply (``stats()`` returns to zero connections / zero pending either way). SIGTERM stops
accepting connections and requests, answers what is queued or running, closes the connections
with code 1001 (going away), and returns.

HTTP ``GET /healthz`` answers ``OK`` (openpi's health check) and ``GET /stats`` the counters as JSON;
with an ``api_key`` the websocket handshake needs ``Authorization: Api-Key KEY`` (what
``WebsocketClientPolicy(api_key=...)`` sends), else HTTP 401.
"""

from __future__ import annotations

import asyncio
import errno
import hmac
import http
import inspect
import json
import logging
import secrets
import signal
import socket
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.protocol import State

from unified_vla import __version__
from unified_vla.errors import ConfigError
from unified_vla.serving.protocol import (
    MAX_IMAGE_SIDE,
    MAX_IMAGE_SIDE_FACTOR,
    PROTOCOL,
    REQUEST_KEYS,
    Request,
    RequestLimits,
    ServedEmbodiment,
    decode_request,
    decoder_limits,
    error_text,
    packb,
    validate_request,
)

log = logging.getLogger("uvla.serve")

DEFAULT_BATCH_WINDOW_MS = 5.0
DEFAULT_MAX_BATCH = 16
MAX_MESSAGE_BYTES = 64 * 2**20  # the most any server takes; each one sizes its own limit (``max_message_bytes``)


def request_limits(policy) -> RequestLimits:
    """The limits a request to this policy is checked against: views at most ``MAX_IMAGE_SIDE_FACTOR``
    times the preset's image side (a larger view costs the model thread more than it serves: resize it on the
    robot side), the instruction's tokens counted with the model's own tokenizer."""
    side = min(MAX_IMAGE_SIDE, MAX_IMAGE_SIDE_FACTOR * int(policy.model.preset.backbone.image_size))
    tokenize, special = _instruction_tokenizer(getattr(policy.processor, "tokenizer", None))
    return RequestLimits(max_image_side=side, tokenize=tokenize, special_tokens=special)


def _instruction_tokenizer(tokenizer):
    """(instruction -> token ids, the special tokens) from a copy of the policy's tokenizer: the model's
    thread calls the original, and a ``transformers`` fast tokenizer is not safe to call from two threads
    at once (it resets its Rust tokenizer's truncation per call: "Already borrowed")."""
    if tokenizer is None:
        return None, ()
    backend = getattr(tokenizer, "backend_tokenizer", None)
    if backend is not None:
        from tokenizers import Tokenizer

        copy = Tokenizer.from_str(backend.to_str())
        special = tuple(t.content for t in copy.get_added_tokens_decoder().values() if t.special)
        return (lambda text: copy.encode(text, add_special_tokens=False).ids), special
    import copy as copying
    import threading

    clone, lock = copying.deepcopy(tokenizer), threading.Lock()

    def tokenize(text: str) -> list[int]:
        with lock:
            return clone(text, add_special_tokens=False)["input_ids"]

    return tokenize, tuple(getattr(tokenizer, "all_special_tokens", ()))


def max_message_bytes(served: dict[str, ServedEmbodiment], limits: RequestLimits) -> int:
    """The largest websocket frame a request can need: every camera at the largest side, plus 1 MiB for
    the rest (noise, state, instruction, keys). websockets buffers a whole message before we see it, so
    a larger one is refused there (close code 1009) and a connection costs at most this."""
    cameras = max(len(body.cameras) for body in served.values())
    return min(MAX_MESSAGE_BYTES, cameras * limits.max_image_side ** 2 * 3 + 2**20)


def served_embodiments(policy, default_dataset: str | None = None) -> dict[str, ServedEmbodiment]:
    """The embodiments a checkpoint can act for: those of the datasets its lineage has stats for
    (actions are un-normalised with a dataset's stats, so no stats means no native actions), each
    described by the prompt the checkpoint trained with (``stored_embodiment``)."""
    records = _stats_records(policy)
    if default_dataset is not None and default_dataset not in records:
        raise ConfigError("--dataset", default_dataset, f"the checkpoint has stats for: {', '.join(records)}")
    by_body: dict[str, list[str]] = {}
    for name, record in records.items():
        by_body.setdefault(record["embodiment"], []).append(name)
    served = {}
    for body_name, datasets in by_body.items():
        body = stored_embodiment(policy, body_name)
        if default_dataset is not None and records[default_dataset]["embodiment"] == body_name:
            default = default_dataset
        else:
            default = _default_dataset(records, body_name, datasets)
        served[body_name] = ServedEmbodiment(body_name, tuple(body.cameras), body.num_state_channels,
                                             tuple(datasets), default, body)
    return served


def stored_embodiment(policy, name: str):
    """The prompt ``name`` as the checkpoint trained with it -- what ``Policy.predict`` uses -- never the file
    now on the prompt search path: a server started where the prompt is gone must still serve (it exited 2 with
    ``unknown embodiment`` before), and one started beside an edited prompt must advertise and accept what the
    model was trained on (it advertised the edited cameras and chunk, then refused every request). Through
    ``policy.embodiment`` where there is one, so an edited file gives ``predict``'s one warning; a wrapped policy
    (tests, benchmarks) is read from its lineage; a checkpoint older than the record from prompts/, as predict does."""
    lookup = getattr(policy, "embodiment", None)
    if callable(lookup):
        return lookup(name)
    from unified_vla.embodiment import Embodiment, load_embodiment

    stored = (getattr(policy.lineage, "embodiments", None) or {}).get(name)
    return Embodiment.model_validate(stored) if stored is not None else load_embodiment(name)


def _stats_records(policy) -> dict[str, dict]:
    stats = policy.lineage.normalization_stats
    if not stats:
        raise ConfigError("checkpoint", policy.lineage.preset, "its lineage has no normalization stats: "
                          "it cannot turn the model's normalised chunks into native actions")
    return stats


def _default_dataset(records: dict[str, dict], body_name: str, datasets: list[str]) -> str:
    """The dataset whose stats a request without ``dataset`` gets (as ``uvla eval`` picks it); an
    embodiment trained on several datasets with different stats gets the first, and says so in the
    metadata (``datasets``), so a client that cares names one."""
    from unified_vla.data.stats import DatasetStats
    from unified_vla.policy import dataset_for_embodiment

    stats = {name: DatasetStats.from_dict(records[name]) for name in datasets}
    try:
        return dataset_for_embodiment(stats, body_name, None)
    except ConfigError:
        return datasets[0]


def server_metadata(policy, served: dict[str, ServedEmbodiment], batch_window_ms: float, max_batch: int,
                    limits: RequestLimits | None = None) -> dict:
    """What a client reads on connect: enough to build valid requests and interpret the actions (each
    embodiment as the checkpoint stores it: ``served``'s prompts)."""
    from unified_vla.training.lineage import lineage_digest

    limits = limits or request_limits(policy)
    preset = policy.model.preset
    lineage = policy.lineage
    records = _stats_records(policy)
    embodiments = {}
    for name, spec in served.items():
        body = spec.body
        embodiments[name] = {
            "cameras": list(body.cameras),
            "chunk_steps": policy.processor.chunk_steps(body),  # rows of "actions"
            "action_channels": [{"name": c.name, "unit": c.unit} for c in body.action_channels],
            "state_channels": [{"name": c.name, "unit": c.unit} for c in body.state_channels],
            "fps": records[spec.default_dataset].get("fps") or body.control_frequency_hz,
            "datasets": {d: {"fps": records[d].get("fps") or body.control_frequency_hz} for d in spec.datasets},
            "default_dataset": spec.default_dataset,
        }
    return {
        "server": "uvla serve", "version": __version__, "protocol": PROTOCOL,
        "preset": preset.name, "stage": lineage.stage, "step": lineage.step,
        "lineage_sha256": lineage_digest(lineage.to_json()),
        "horizon": preset.action.horizon, "action_dim": preset.action.action_dim,  # the noise's [H, K]
        "num_inference_steps": getattr(policy, "num_steps", None) or preset.flow.num_inference_steps,
        "image_size": preset.backbone.image_size,  # the side every view is resized to
        "embodiments": embodiments,
        "request_keys": list(REQUEST_KEYS),
        "limits": {**limits.metadata(), "max_message_bytes": max_message_bytes(served, limits)},
        "batch_window_ms": batch_window_ms, "max_batch": max_batch,
    }


def listen_error(host: str, port: int, err: OSError) -> ConfigError:
    """Why the server cannot listen, as the option to change: ``--host`` (no such address here, or no
    address at all) or ``--port`` (in use, or privileged)."""
    if isinstance(err, socket.gaierror):
        return ConfigError("--host", host, f"is not an address or a host name that resolves ({err.strerror}); "
                           "e.g. 127.0.0.1 (this machine only) or 0.0.0.0 (every interface)")
    if err.errno == errno.EADDRNOTAVAIL:
        return ConfigError("--host", host, "is not an address of this machine; e.g. 127.0.0.1 or 0.0.0.0")
    if err.errno == errno.EADDRINUSE:
        return ConfigError("--port", port, f"is in use on {host}; stop what listens there or pick another (--port 0: any free one)")
    if err.errno == errno.EACCES:
        return ConfigError("--port", port, "needs privileges to listen on (ports below 1024); pick one >= 1024")
    return ConfigError("--port", port, f"cannot listen on {host}:{port} ({err.strerror or err})")


@dataclass
class _Job:
    request: Request
    connection: ServerConnection
    future: asyncio.Future
    received: float  # time.monotonic()
    reply: Any = field(default=None)


class PolicyServer:
    def __init__(
        self,
        policy,
        *,
        host: str = "127.0.0.1",
        port: int = 8000,
        default_dataset: str | None = None,
        batch_window_ms: float = DEFAULT_BATCH_WINDOW_MS,
        max_batch: int = DEFAULT_MAX_BATCH,
        api_key: str | None = None,
    ) -> None:
        if not 0 <= batch_window_ms <= 10_000:
            raise ConfigError("--batch-window-ms", batch_window_ms, "must be within 0..10000 ms")
        if max_batch < 1:
            raise ConfigError("--max-batch", max_batch, "must be >= 1")
        if api_key is not None and not api_key:
            raise ConfigError("--api-key", api_key, "must not be empty")
        self.policy = policy
        self.host, self.port = host, port
        self.batch_window = batch_window_ms / 1000.0
        self.max_batch = max_batch
        self.api_key = api_key
        self.served = served_embodiments(policy, default_dataset)
        self.limits = request_limits(policy)
        self.metadata = server_metadata(policy, self.served, batch_window_ms, max_batch, self.limits)
        self.noise_shape = (self.metadata["horizon"], self.metadata["action_dim"])
        # a Policy turns a N(0, I) draw into its initial noise (``eps``: through an RL noise actor if it has one); a
        # wrapper that takes only ``noise`` gets the draw as the noise
        self._policy_takes_eps = "eps" in inspect.signature(policy.predict_batch).parameters
        self._decoder_limits = decoder_limits(self.served, self.noise_shape, self.limits)
        # the noise of requests that bring neither noise nor seed: a generator of its own, seeded at random
        self._generator = torch.Generator().manual_seed(secrets.randbits(63))
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="uvla-predict")
        self._queue: asyncio.Queue[_Job] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._connections = 0
        self._pending = 0  # requests accepted and not yet answered (queued, in a batch, or being sent)
        self._draining = False
        self._counts = {"answered": 0, "refused": 0, "batches": 0, "dropped": 0}
        self.url: str | None = None

    # ---- running ------------------------------------------------------------------------------
    def serve_forever(self, ready: Callable[[str], None] | None = None) -> None:
        """Serve until SIGTERM or SIGINT, then drain and return. ``ready(url)`` once listening."""
        asyncio.run(self.run(ready))

    async def run(self, ready: Callable[[str], None] | None = None, stop: asyncio.Event | None = None) -> None:
        """Serve until ``stop`` is set (or SIGTERM / SIGINT when run in the main thread), then drain."""
        loop = asyncio.get_running_loop()
        stop = stop or asyncio.Event()
        self._queue = asyncio.Queue()
        self._loop = loop
        signals = []
        try:
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(sig, stop.set)
                signals.append(sig)
        except (ValueError, RuntimeError):  # not the main thread (tests, the bench): ``stop`` only
            pass
        try:
            server = await serve(self._handle, self.host, self.port, compression=None,
                                 max_size=self.metadata["limits"]["max_message_bytes"], process_request=self._process_request)
        except OSError as err:  # the port in use, a host that is no address of this machine: one line, not a traceback
            for sig in signals:
                loop.remove_signal_handler(sig)
            self._executor.shutdown(wait=False)
            raise listen_error(self.host, self.port, err) from None
        async with server:
            host, port = server.sockets[0].getsockname()[:2]
            self.port = port
            self.url = f"ws://{host}:{port}"
            batcher = asyncio.create_task(self._batcher())
            log.info("serving %s (%s, embodiments %s) at %s", self.metadata["preset"], self.metadata["stage"],
                     ", ".join(self.served), self.url)
            if ready is not None:
                ready(self.url)
            await stop.wait()
            for sig in signals:  # a second SIGTERM / Ctrl-C during the drain stops the process at once
                loop.remove_signal_handler(sig)
            await self._drain(server)
            batcher.cancel()
        self._executor.shutdown(wait=True)
        log.info("stopped: %s", json.dumps(self._counts))

    async def _drain(self, server) -> None:
        self._draining = True
        server.close(close_connections=False)  # no new connections
        log.info("draining: %d pending request(s)", self._pending)
        while self._pending:
            await asyncio.sleep(0.005)
        await asyncio.gather(*(c.close(1001, "uvla serve is shutting down") for c in list(server.connections)),
                             return_exceptions=True)
        await server.wait_closed()

    def stats(self) -> dict:
        """Counters (also ``GET /stats``): open connections and pending requests go back to 0."""
        return {"connections": self._connections, "pending": self._pending,
                "queued": 0 if self._queue is None else self._queue.qsize(), "draining": self._draining,
                "tasks": 0 if self._loop is None else len(asyncio.all_tasks(self._loop)), **self._counts}

    # ---- one connection ----------------------------------------------------------------------
    def _process_request(self, connection: ServerConnection, request):
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        if request.path == "/stats":
            return connection.respond(http.HTTPStatus.OK, json.dumps(self.stats()) + "\n")
        if self.api_key is not None:
            given = request.headers.get("Authorization", "")
            if not hmac.compare_digest(given.encode(), f"Api-Key {self.api_key}".encode()):
                log.warning("refused a connection from %s: missing or wrong api key", connection.remote_address)
                return connection.respond(http.HTTPStatus.UNAUTHORIZED, "missing or wrong api key "
                                          "(send the header 'Authorization: Api-Key KEY')\n")
        return None

    async def _handle(self, connection: ServerConnection) -> None:
        self._connections += 1
        peer = connection.remote_address
        log.info("connection from %s opened", peer)
        try:
            await connection.send(packb(self.metadata))
            prev_total_ms = None
            while True:
                frame = await connection.recv()
                start = time.monotonic()
                self._pending += 1  # from here: a drain waits for this request (it may be in a checking thread)
                try:
                    try:
                        if self._draining:
                            raise ConfigError("server", "shutting down", "this server is draining (SIGTERM) and "
                                              "takes no new requests; connect to its replacement")
                        request = await asyncio.to_thread(self._check, frame)
                    except ConfigError as err:
                        self._counts["refused"] += 1
                        log.warning("refused a request from %s: %s", peer, err)
                        await connection.send(error_text(err))
                        continue
                    job = _Job(request, connection, asyncio.get_running_loop().create_future(), start)
                    self._queue.put_nowait(job)
                    reply = await job.future
                    if reply is None:  # dropped: the connection closed before its batch ran
                        break
                    if isinstance(reply, ConfigError):
                        await connection.send(error_text(reply))
                        continue
                    if prev_total_ms is not None:  # openpi's field: the previous request, its send included
                        reply["server_timing"]["prev_total_ms"] = prev_total_ms
                    await connection.send(packb(reply))
                    self._counts["answered"] += 1
                finally:
                    self._pending -= 1
                prev_total_ms = (time.monotonic() - start) * 1000
        except ConnectionClosed:
            pass
        finally:
            self._connections -= 1
            log.info("connection from %s closed", peer)

    def _check(self, frame: bytes | str) -> Request:
        """Runs in a thread, off the loop: decode within the limits, then check field by field."""
        return validate_request(decode_request(frame, self._decoder_limits), self.served, self.noise_shape, self.limits)

    # ---- batching ----------------------------------------------------------------------------
    async def _batcher(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            batch = [await self._queue.get()]
            deadline = loop.time() + self.batch_window
            while len(batch) < self.max_batch:
                if not self._queue.empty():
                    batch.append(self._queue.get_nowait())
                    continue
                # every open connection has its request here (or there is no window): nobody else can join
                remaining = deadline - loop.time()
                if len(batch) >= self._connections or remaining <= 0 or self._draining:
                    break
                try:
                    batch.append(await asyncio.wait_for(self._queue.get(), remaining))
                except TimeoutError:
                    break
            live = []
            for job in batch:
                if job.connection.state is State.OPEN:
                    live.append(job)
                else:
                    self._counts["dropped"] += 1
                    job.future.set_result(None)
            if not live:
                continue
            self._counts["batches"] += 1
            try:
                await loop.run_in_executor(self._executor, self._infer, live)
            except Exception as err:  # _infer answers per request; this is the executor itself failing
                log.error("a batch of %d failed outside the policy", len(live), exc_info=err)
                for job in live:
                    job.reply = job.reply or ConfigError("server", type(err).__name__, "internal error; see the server log")
            for job in live:
                if not job.future.done():
                    job.future.set_result(job.reply)

    def _noise(self, request: Request) -> torch.Tensor:
        """A request's own ``noise`` (the initial noise itself), else its N(0, I) draw (from ``seed`` or the server's
        generator), which an RL ``actor: noise`` checkpoint steers (``Policy.predict_batch``'s ``eps``)."""
        if request.noise is not None:
            return torch.from_numpy(request.noise)
        generator = self._generator if request.seed is None else torch.Generator().manual_seed(request.seed)
        return torch.randn(self.noise_shape, generator=generator)  # [H, K]

    def _predict(self, jobs: list[_Job], noise: torch.Tensor) -> list[np.ndarray]:
        """``predict_batch`` over the jobs: those that sent their noise get it exactly, the others' draws go in as
        ``eps`` (two calls when a batch mixes them; a batch predicts as its requests one at a time)."""
        chunks: list[np.ndarray | None] = [None] * len(jobs)
        for sent in (True, False):
            rows = [i for i, job in enumerate(jobs) if (job.request.noise is not None) is sent]
            if rows:
                observations = [jobs[i].request.observation for i in rows]
                key = "noise" if sent or not self._policy_takes_eps else "eps"
                for i, chunk in zip(rows, self.policy.predict_batch(observations, **{key: noise[rows]}), strict=True):
                    chunks[i] = chunk
        return chunks

    def _infer(self, jobs: list[_Job]) -> None:
        """Runs in the worker thread: sets each job's ``reply`` (a reply dict or a ``ConfigError``)."""
        started = time.monotonic()
        noise = torch.stack([self._noise(job.request) for job in jobs])  # [B, H, K]
        try:
            chunks = self._predict(jobs, noise)
        except Exception as err:
            if len(jobs) == 1:
                jobs[0].reply = self._failure(jobs[0], err)
                return
            for i, job in enumerate(jobs):  # only the request that fails should get the error
                try:
                    chunk = self._predict([job], noise[i:i + 1])[0]
                    job.reply = self._reply(job, chunk, started, 1)
                except Exception as one:
                    job.reply = self._failure(job, one)
            return
        for job, chunk in zip(jobs, chunks, strict=True):
            job.reply = self._reply(job, chunk, started, len(jobs))

    def _reply(self, job: _Job, chunk: np.ndarray, started: float, batch_size: int) -> dict | ConfigError:
        chunk = np.asarray(chunk)
        if not np.isfinite(chunk).all():  # a robot must never be sent NaN to execute, whatever produced it
            bad = int(np.size(chunk) - np.isfinite(chunk).sum())
            return self._failure(job, ConfigError("actions", "NaN/inf", f"the policy produced {bad} non-finite value(s) "
                                                  "in this chunk; refused rather than sent (the server log has the request)"))
        now = time.monotonic()
        return {"actions": chunk, "dataset": job.request.observation["dataset"],  # native [steps, c]
                "server_timing": {"infer_ms": (now - started) * 1000, "queue_ms": (started - job.received) * 1000,
                                  "batch_size": batch_size}}

    def _failure(self, job: _Job, err: Exception) -> ConfigError:
        if isinstance(err, ConfigError):  # the observation, found bad only by the policy itself
            log.warning("refused a request from %s: %s (instruction %r, noise %s, seed %s)", job.connection.remote_address,
                        err, job.request.observation["instruction"][:80],
                        "sent" if job.request.noise is not None else "drawn", job.request.seed)
            self._counts["refused"] += 1
            return err
        log.error("predict failed for a request from %s", job.connection.remote_address, exc_info=err)  # a bug: keep the traceback
        return ConfigError("server", type(err).__name__, f"the policy failed on this request ({err}); "
                           "the server log has the traceback")
