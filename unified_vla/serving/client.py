"""A ``Policy`` that lives behind ``uvla serve``: what ``uvla eval --server`` evaluates.

    policy = RemotePolicy("ws://127.0.0.1:8000")
    summary = evaluate(policy, "uvla/MobileNav-v0", 20, dataset="nav")     # unchanged evaluation loop

It has the two things ``evaluation.runner.evaluate`` uses -- ``predict_batch`` and
``processor.chunk_steps`` -- answered from the server's metadata and replies. The flow noise is
drawn *here*, from torch's global generator, exactly as the in-process ``Policy.predict_batch``
draws it (one ``torch.randn(B, H, K)`` per call), and sent with each request; ``evaluate`` seeds that
generator, so an evaluation through the server sees the same noise, hence the same actions and
the same success, as one in process (tested).

A batch of ``B`` observations goes out on ``B`` connections at once (opened as needed), so the
server batches them as one ``predict_batch``, as it would ``B`` robots. Only ``websockets`` and
``msgpack`` are needed; the openpi client works against the same server too (``examples/``).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from websockets.sync.client import ClientConnection, connect

from unified_vla.errors import ConfigError
from unified_vla.serving.protocol import error_from_text, packb, unpackb


class _RemoteProcessor:
    """``policy.processor`` as far as evaluation needs it: the rows of a predicted chunk."""

    def __init__(self, embodiments: Mapping[str, dict]) -> None:
        self._steps = {name: spec["chunk_steps"] for name, spec in embodiments.items()}

    def chunk_steps(self, body) -> int:
        if body.name not in self._steps:
            raise ConfigError("embodiment", body.name, f"the server serves: {', '.join(self._steps)}")
        return self._steps[body.name]


class RemotePolicy:
    def __init__(self, url: str, api_key: str | None = None, open_timeout: float = 10.0) -> None:
        if not url.startswith(("ws://", "wss://")):
            raise ConfigError("--server", url, "expected a websocket URL such as ws://127.0.0.1:8000")
        self.url = url
        self._api_key = api_key
        self._open_timeout = open_timeout
        self._connections: list[ClientConnection] = []
        self.metadata = self._connect()[1]
        self.processor = _RemoteProcessor(self.metadata["embodiments"])
        self.noise_shape = (int(self.metadata["horizon"]), int(self.metadata["action_dim"]))

    def _connect(self) -> tuple[ClientConnection, dict]:
        headers = {"Authorization": f"Api-Key {self._api_key}"} if self._api_key else None
        try:
            connection = connect(self.url, compression=None, max_size=None, additional_headers=headers,
                                 open_timeout=self._open_timeout, legacy=True)  # kept open in a pool
        except OSError as err:  # refused, unreachable, timed out
            raise ConfigError("--server", self.url, f"cannot connect ({err}); is `uvla serve` running there?") from None
        except Exception as err:  # websockets' InvalidStatus (401: the api key), InvalidHandshake, ...
            raise ConfigError("--server", self.url, f"the server refused the connection ({err})") from None
        metadata = unpackb(connection.recv(timeout=self._open_timeout))
        if not isinstance(metadata, dict) or "embodiments" not in metadata:
            connection.close()
            raise ConfigError("--server", self.url, "its first frame is not uvla serve metadata (another server?)")
        self._connections.append(connection)
        return connection, metadata

    def predict(self, observation: Mapping, noise: torch.Tensor | None = None) -> np.ndarray:
        """Native action chunk ``float64[steps, c]``, as ``Policy.predict``."""
        return self.predict_batch([observation], None if noise is None else noise[None])[0]

    def predict_batch(self, observations: list[Mapping], noise: torch.Tensor | None = None) -> list[np.ndarray]:
        if noise is None:
            noise = torch.randn((len(observations), *self.noise_shape))  # [B, H, K], as Policy.predict_batch draws it
        while len(self._connections) < len(observations):
            self._connect()
        rows = noise.detach().cpu().numpy().astype(np.float32)
        for connection, observation, row in zip(self._connections, observations, rows):  # all sent, then all read
            connection.send(packb({**observation, "noise": row}))
        frames = [connection.recv() for connection in self._connections[: len(observations)]]  # every reply read,
        for frame in frames:  # so that an error leaves no stale reply on a connection
            if isinstance(frame, str):
                raise error_from_text(frame, f"server {self.url}")
        return [np.asarray(unpackb(frame)["actions"]) for frame in frames]

    def close(self) -> None:
        for connection in self._connections:
            connection.close()
        self._connections.clear()

    def __enter__(self) -> RemotePolicy:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
