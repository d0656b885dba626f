"""openpi's websocket wire protocol, and what a request must hold before it reaches the policy.

The wire (``openpi/serving/websocket_policy_server.py`` and ``openpi_client``, matched frame for
frame so the unmodified ``openpi-client`` talks to ``uvla serve``)::

    server -> client   binary   msgpack-numpy(metadata dict)            once, on connect
    client -> server   binary   msgpack-numpy(observation dict)         a request
    server -> client   binary   msgpack-numpy({"actions": [steps, c], "server_timing": {...}, ...})
                    or text     an error (one request's; the connection stays open)

msgpack-numpy encodes an array as the map ``{b"__ndarray__": True, b"data": raw bytes, b"dtype":
dtype.str, b"shape": shape}`` and a numpy scalar as ``{b"__npgeneric__": True, ...}``; it is
re-implemented here (``openpi_client.msgpack_numpy``'s 30 lines) so the server needs only
``msgpack``, and it refuses object / void dtypes on decode, where pickle would be the only way in.

Errors: ``openpi_client``'s ``infer`` raises ``RuntimeError("Error in inference server:\\n" + text)``
for any text frame, so an error is a text frame -- openpi sends a traceback there and closes the
connection; we send a JSON object whose first key is the one-line ``ConfigError`` message, then
``field`` / ``value`` / ``allowed``, and keep serving. An unmodified client shows the message, ours
(``serving.client``) re-raises it as the same ``ConfigError``.

A request (every key but ``embodiment`` / ``instruction`` optional)::

    embodiment    str                  one the checkpoint has stats for (metadata "embodiments")
    instruction   str                  the task, e.g. "go to the red door"
    images        {view: uint8[H, W, 3]}  views of that embodiment's cameras; a missing view is not fed
    state         float[c_s]           native proprio, c_s = the embodiment's state channels, finite
    dataset       str                  whose stats un-normalise the actions (default: the server's)
    noise         float[H, K]          the flow's initial noise (exactly what ``Policy.predict`` takes)
    seed          int                  or: noise = torch.randn(H, K) from a generator seeded with it

Neither ``noise`` nor ``seed``: the server draws the noise. Either one makes the reply a function
of the request alone, whichever other clients' requests it is batched with.
"""

from __future__ import annotations

import difflib
import functools
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from unified_vla.errors import ConfigError, _short_repr, unknown_name_error

PROTOCOL = "openpi-websocket/msgpack-numpy"
REQUEST_KEYS = ("embodiment", "instruction", "images", "state", "dataset", "noise", "seed")
MAX_IMAGE_SIDE = 4096  # pixels; the processor resizes every view to the preset's image_size anyway
MAX_INSTRUCTION_CHARS = 2000


# ---- msgpack-numpy (byte for byte openpi_client.msgpack_numpy) --------------------------------------
def _pack_array(obj: Any) -> Any:
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"Unsupported dtype: {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _unpack_array(obj: dict) -> Any:
    if b"__ndarray__" in obj:
        dtype = np.dtype(obj[b"dtype"])
        if dtype.kind in ("V", "O"):  # object arrays would need pickle; structured ones are never ours
            raise ValueError(f"dtype {dtype.str} is not accepted")
        return np.ndarray(buffer=obj[b"data"], dtype=dtype, shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        dtype = np.dtype(obj[b"dtype"])
        if dtype.kind in ("V", "O"):
            raise ValueError(f"dtype {dtype.str} is not accepted")
        return dtype.type(obj[b"data"])
    return obj


packb = functools.partial(msgpack.packb, default=_pack_array)


def unpackb(data: bytes) -> Any:
    return msgpack.unpackb(data, object_hook=_unpack_array)


def decode_request(frame: bytes | str) -> Any:
    """A received frame -> the Python object it encodes; a ``ConfigError`` on field ``message`` if it
    is not one binary msgpack-numpy value."""
    if isinstance(frame, str):
        raise ConfigError("message", frame, "expected a binary msgpack-numpy frame, got a text frame")
    try:
        return unpackb(frame)
    except Exception as err:  # msgpack's ExtraData / FormatError / ValueError, numpy's buffer and dtype errors
        raise ConfigError("message", bytes(frame[:32]),
                          f"not a msgpack-numpy frame ({type(err).__name__}: {_short_repr(str(err), 80)})") from None


# ---- errors on the wire ---------------------------------------------------------------------------
def error_text(err: ConfigError) -> str:
    """The text frame for a refused request: JSON, the readable message first."""
    value = err.value if isinstance(err.value, (int, float, bool, type(None))) else _short_repr(err.value)
    if isinstance(err.value, str) and len(err.value) <= 120:
        value = err.value
    return json.dumps({"message": str(err), "field": err.field, "value": value,
                       "allowed": err.allowed, "error": type(err).__name__})


class ServedError(ConfigError):
    """A request the server refused: its field, value (as the server printed it) and message."""

    def __init__(self, field: str, value: Any, allowed: str, message: str, source: str) -> None:
        self.served_message = message
        super().__init__(field, value, allowed, source=source)

    def _message(self) -> str:  # the server's own line, not a repr of the value's repr
        return f"{self.source}: {self.served_message}"


def error_from_text(text: str, source: str) -> ConfigError:
    """Our client's side of ``error_text``: the same error, attributed to the server."""
    try:
        data = json.loads(text)
        return ServedError(str(data["field"]), data["value"], str(data["allowed"]), str(data["message"]), source)
    except (ValueError, KeyError, TypeError):  # a server that is not ours (openpi's traceback text)
        return ConfigError("server", source, f"answered with an error: {_short_repr(text, 400)}")


# ---- what the server serves -----------------------------------------------------------------------
@dataclass(frozen=True)
class ServedEmbodiment:
    """One embodiment the checkpoint can act for: what a request for it is checked against."""

    name: str
    cameras: tuple[str, ...]
    state_channels: int
    datasets: tuple[str, ...]  # the checkpoint's datasets of this embodiment (their stats)
    default_dataset: str


@dataclass(frozen=True)
class Request:
    """A checked observation, as ``Policy.predict`` takes it (``dataset`` always set), and its noise."""

    observation: dict
    noise: np.ndarray | None  # float32 [H, K]
    seed: int | None


def validate_request(raw: Any, served: Mapping[str, ServedEmbodiment], noise_shape: tuple[int, int]) -> Request:
    """The request ``raw`` (a decoded frame) checked field by field; a ``ConfigError`` naming the first
    bad field and its value. Everything ``Policy.predict`` could fail on inside a batch is checked here,
    so one client's malformed observation never costs the others their batch."""
    if not isinstance(raw, dict):
        raise ConfigError("message", raw, f"expected a map of observation fields ({', '.join(REQUEST_KEYS)}), "
                          f"got {type(raw).__name__}")
    for key in raw:
        if not isinstance(key, str):
            raise ConfigError("message", key, "observation keys must be strings")
        if key not in REQUEST_KEYS:
            raise ConfigError(key, raw[key], f"unknown observation key; known: {', '.join(REQUEST_KEYS)}",
                              suggestions=difflib.get_close_matches(key, REQUEST_KEYS, n=2, cutoff=0.5))
    for key in ("embodiment", "instruction"):
        if key not in raw:
            raise ConfigError(key, "<missing>", "this observation key is required")
    name = raw["embodiment"]
    if not isinstance(name, str) or name not in served:
        if isinstance(name, str):
            raise unknown_name_error("embodiment", name, served)
        raise ConfigError("embodiment", name, f"must be a string naming one of: {', '.join(served)}")
    body = served[name]
    instruction = raw["instruction"]
    if not isinstance(instruction, str) or not instruction.strip() or len(instruction) > MAX_INSTRUCTION_CHARS:
        raise ConfigError("instruction", instruction, f"must be a non-empty string of at most {MAX_INSTRUCTION_CHARS} characters")
    observation = {"embodiment": name, "instruction": instruction, "images": _images(raw.get("images", {}), body),
                   "dataset": _dataset(raw.get("dataset"), body)}
    if body.state_channels or raw.get("state") is not None:
        observation["state"] = _state(raw.get("state", "<missing>"), body)
    noise, seed = _noise(raw.get("noise"), raw.get("seed"), noise_shape)
    return Request(observation, noise, seed)


def _images(images: Any, body: ServedEmbodiment) -> dict[str, np.ndarray]:
    if not isinstance(images, dict):
        raise ConfigError("images", images, "must map view name -> uint8 [H, W, 3] image")
    out = {}
    for view, image in images.items():
        if not isinstance(view, str) or view not in body.cameras:
            raise ConfigError("images", view, f"unknown view; {body.name} has cameras: {', '.join(body.cameras)}")
        field = f"images.{view}"
        if not isinstance(image, np.ndarray):
            raise ConfigError(field, image, "must be a numpy uint8 [H, W, 3] array")
        shape = f"{image.dtype}{list(image.shape)}"
        if image.dtype != np.uint8:
            raise ConfigError(field, shape, "expected dtype uint8 (RGB, 0..255)")
        if image.ndim != 3 or image.shape[-1] != 3 or not all(1 <= s <= MAX_IMAGE_SIDE for s in image.shape[:2]):
            raise ConfigError(field, shape, f"expected shape [H, W, 3] with 1 <= H, W <= {MAX_IMAGE_SIDE}")
        out[view] = np.array(image)  # a writable copy: the decoded one is a view of the read-only frame
    return out


def _dataset(dataset: Any, body: ServedEmbodiment) -> str:
    if dataset is None:
        return body.default_dataset
    if not isinstance(dataset, str) or dataset not in body.datasets:
        raise ConfigError("dataset", dataset, f"the checkpoint's datasets of {body.name}: {', '.join(body.datasets)}")
    return dataset


def _state(state: Any, body: ServedEmbodiment) -> np.ndarray:
    if isinstance(state, (list, tuple)) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in state):
        state = np.asarray(state, dtype=np.float64)
    if not isinstance(state, np.ndarray) or state.dtype.kind not in "fiu":
        raise ConfigError("state", state, f"must be a numeric [{body.state_channels}] array (native units)")
    if state.shape != (body.state_channels,):
        raise ConfigError("state", f"{state.dtype}{list(state.shape)}",
                          f"{body.name} has {body.state_channels} state channels: expected shape [{body.state_channels}]")
    state = state.astype(np.float64)
    if not np.isfinite(state).all():
        raise ConfigError("state", state.tolist(), "must be finite (no NaN / inf)")
    return state


def _noise(noise: Any, seed: Any, shape: tuple[int, int]) -> tuple[np.ndarray | None, int | None]:
    if noise is not None and seed is not None:
        raise ConfigError("seed", seed, "give either noise or seed, not both")
    if seed is not None:
        if isinstance(seed, np.integer):
            seed = int(seed)
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
            raise ConfigError("seed", seed, "must be an integer in [0, 2**63)")
        return None, seed
    if noise is None:
        return None, None
    if not isinstance(noise, np.ndarray) or noise.dtype.kind != "f":
        raise ConfigError("noise", noise, f"must be a float [{shape[0]}, {shape[1]}] array")
    if noise.shape != shape:
        raise ConfigError("noise", f"{noise.dtype}{list(noise.shape)}", f"expected shape [{shape[0]}, {shape[1]}] (horizon, action_dim)")
    if not np.isfinite(noise).all():
        raise ConfigError("noise", "NaN/inf", "must be finite")
    return noise.astype(np.float32), None
