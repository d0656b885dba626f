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
    instruction   str                  the task, e.g. "go to the red door"; <= 2000 UTF-8 bytes and
                                       <= 128 tokens of the model's tokenizer, no special token in it
    images        {view: uint8[H, W, 3]}  views of that embodiment's cameras; a missing view is not fed;
                                       H, W <= 10x the model's image side (metadata "limits")
    state         float[c_s]           native proprio, c_s = the embodiment's state channels, finite;
                                       required when it has state channels

The embodiment's cameras, state channels and chunk are the checkpoint's (its lineage's stored prompts),
never a prompt file on disk: a robot's request is checked against what the model trained with.
    dataset       str                  whose stats un-normalise the actions (default: the server's)
    noise         float[H, K]          the flow's initial noise (exactly what ``Policy.predict`` takes),
                                       finite as float32 and |noise| <= 100 (a standard-normal draw)
    seed          int                  or: noise = torch.randn(H, K) from a generator seeded with it

Neither ``noise`` nor ``seed``: the server draws the noise. Either one makes the reply a function
of the request alone, whichever other clients' requests it is batched with.

Limits (``RequestLimits``, stated in the metadata's ``limits``), because a request's cost must not
depend on more than its fields' declared shapes. Issue 38, on qwen-vla-tiny (2 CPU cores): 2000 emoji
(2000 characters, but 8000 bytes and 8000 tokens) took 11.8 s of prefill while every other client
waited, and a 62.9 MiB frame of one msgpack map cost 4.6 GB and 31 s to decode. So the instruction
is bounded in bytes (what the tokenizer walks) and tokens (what attention costs: 128 add ~20% to a
tiny forward of ~45 ms CPU), a view's sides in multiples of the model's input side (the resize is the
view's cost: a 640 x 640 view adds ~15% to that forward, a 1080p one ~100%, a 4096 x 4096 one ~10x),
and a frame is decoded with msgpack's length limits sized from the metadata
(``decoder_limits``) and a budget of maps and arrays, so a hostile frame is refused after reading a
header, not after building the object it describes. The bound on the noise is not about cost:
``noise`` of 1e300 (finite as float64) or 1e30 (finite as float32) made every action NaN; a
standard-normal draw never exceeds 100 (P(|z| > 10) is 1.5e-23 per cell), and the server refuses a
chunk that still came out non-finite rather than send it.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from unified_vla.embodiment import Embodiment
from unified_vla.errors import ConfigError, _short_repr, unknown_name_error

PROTOCOL = "openpi-websocket/msgpack-numpy"
REQUEST_KEYS = ("embodiment", "instruction", "images", "state", "dataset", "noise", "seed")
MAX_IMAGE_SIDE = 4096  # pixels; the processor resizes every view to the preset's image_size anyway
MAX_IMAGE_SIDE_FACTOR = 10  # a view's side at most this times the preset's image_size (and MAX_IMAGE_SIDE)
MAX_INSTRUCTION_BYTES = 2000  # UTF-8; so at most 2000 characters, as before, and a few ms of tokenizing
MAX_INSTRUCTION_TOKENS = 128  # of the model's tokenizer; a MobileNav prompt is ~100 tokens, its instruction ~5
MAX_NOISE_ABS = 100.0  # |noise| of a standard-normal draw; ~1e6 sigma beyond anything torch.randn returns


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
    """Decode a frame from a trusted peer (our client reading the server's replies); a request from a
    client goes through ``decode_request`` and its limits."""
    return msgpack.unpackb(data, object_hook=_unpack_array)


def decoder_limits(served: Mapping[str, ServedEmbodiment], noise_shape: tuple[int, int], limits: RequestLimits) -> dict:
    """msgpack's length limits, and our budget of maps and arrays (``max_containers``), for one request.

    msgpack alone sizes every limit by the frame, so a 62.9 MiB frame may hold a map of 31 million
    entries. A valid request holds: a map of the request keys, one of at most the cameras, and per array
    a 4-key map, its shape and one bin (a view, the largest; the noise, float128 at most; the state).
    Each limit has room to spare so that a request just past a field's own limit is still decoded and
    refused by that field's name: maps twice the keys, strings 8x the instruction's bytes, arrays 64
    (numpy's most dimensions) or the widest state (a state may come as a list)."""
    cameras = max(len(body.cameras) for body in served.values())
    state = max(body.state_channels for body in served.values())
    view = limits.max_image_side ** 2 * 3
    return {"max_str_len": 8 * limits.max_instruction_bytes, "max_bin_len": max(view, noise_shape[0] * noise_shape[1] * 16, state * 16),
            "max_array_len": max(64, state), "max_map_len": 2 * max(len(REQUEST_KEYS), cameras, 4), "max_ext_len": 0,
            "max_containers": 16 + 4 * cameras + 2 * len(REQUEST_KEYS)}


def decode_request(frame: bytes | str, limits: Mapping[str, int] | None = None) -> Any:
    """A received frame -> the Python object it encodes; a ``ConfigError`` on field ``message`` if it
    is not one binary msgpack-numpy value within ``limits`` (``decoder_limits``; none: msgpack's own)."""
    if isinstance(frame, str):
        raise ConfigError("message", frame, "expected a binary msgpack-numpy frame, got a text frame")
    limits = dict(limits or {})
    budget = limits.pop("max_containers", None)
    containers = 0

    def counted(obj):  # called once per map / array, as soon as it is built: the budget stops a nest of them
        nonlocal containers
        containers += 1
        if budget is not None and containers > budget:
            raise ValueError(f"more than {budget} maps and arrays (a request has at most that many)")
        return obj

    try:
        return msgpack.unpackb(frame, object_hook=lambda obj: _unpack_array(counted(obj)), list_hook=counted, **limits)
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
    body: Embodiment  # the prompt the checkpoint trained with (its lineage's), what a request is checked against


@dataclass(frozen=True)
class RequestLimits:
    """What one request may cost (the module docstring says why each bound is there).

    ``tokenize``: instruction -> its token ids, with the model's tokenizer (none: bytes only);
    ``special_tokens``: the tokenizer's control tokens (image placeholder, view tags, pad, eos), which
    only the processor may place: one inside an instruction would add an image slot with no image,
    or end the prompt early."""

    max_image_side: int = MAX_IMAGE_SIDE
    max_instruction_bytes: int = MAX_INSTRUCTION_BYTES
    max_instruction_tokens: int = MAX_INSTRUCTION_TOKENS
    max_noise_abs: float = MAX_NOISE_ABS
    tokenize: Callable[[str], Sequence[int]] | None = None
    special_tokens: tuple[str, ...] = ()

    def metadata(self) -> dict:
        return {"max_instruction_bytes": self.max_instruction_bytes, "max_instruction_tokens": self.max_instruction_tokens,
                "max_image_side": self.max_image_side, "max_noise_abs": self.max_noise_abs}


@dataclass(frozen=True)
class Request:
    """A checked observation, as ``Policy.predict`` takes it (``dataset`` always set), and its noise."""

    observation: dict
    noise: np.ndarray | None  # float32 [H, K]
    seed: int | None


def validate_request(raw: Any, served: Mapping[str, ServedEmbodiment], noise_shape: tuple[int, int],
                     limits: RequestLimits | None = None) -> Request:
    """The request ``raw`` (a decoded frame) checked field by field; a ``ConfigError`` naming the first
    bad field and its value. Everything ``Policy.predict`` could fail on inside a batch is checked here,
    so one client's malformed observation never costs the others their batch, and so is what would make
    it cost more than a normal one (``limits``).

    The observation itself (keys, instruction, images per view, state) goes through ``check_observation``,
    the check ``Policy.predict`` runs, against the checkpoint's stored prompts: a request is refused here
    exactly when, and with the words with which, ``predict`` would refuse it. Only what costs the server
    (the limits), the noise / seed and the dataset are checked here alone; and the state is asked for
    whatever the preset, so one request fits every checkpoint of that robot."""
    from unified_vla.policy import check_observation

    limits = limits or RequestLimits()
    if not isinstance(raw, dict):
        raise ConfigError("message", raw, f"expected a map of observation fields ({', '.join(REQUEST_KEYS)}), "
                          f"got {type(raw).__name__}")
    for key in raw:
        if not isinstance(key, str):
            raise ConfigError("message", key, "observation keys must be strings")

    def embodiment_of(name: str):
        if name not in served:
            raise unknown_name_error("embodiment", name, served)
        return served[name].body

    checked = check_observation(raw, embodiment_of, state_required=True, max_image_side=limits.max_image_side,
                                extra_keys=("noise", "seed"))
    body = served[checked["embodiment"]]
    observation = {"embodiment": body.name, "instruction": _instruction(checked["instruction"], limits),
                   "images": checked["images"], "dataset": _dataset(raw.get("dataset"), body)}
    if "state" in checked:
        observation["state"] = checked["state"]
    noise, seed = _noise(raw.get("noise"), raw.get("seed"), noise_shape, limits.max_noise_abs)
    return Request(observation, noise, seed)


def _instruction(instruction: str, limits: RequestLimits) -> str:
    """Bytes first (cheap, and they bound the tokenizer's work), then the special tokens, then the tokens
    (what the prefill costs): 2000 characters may be 8000 bytes and 8000 tokens. (That it is a non-empty
    string, ``check_observation`` has checked.)"""
    bytes_limit, token_limit = limits.max_instruction_bytes, limits.max_instruction_tokens
    size = len(instruction.encode("utf-8", errors="surrogatepass"))
    if size > bytes_limit:
        raise ConfigError("instruction", instruction, f"is {size} UTF-8 bytes ({len(instruction)} characters); "
                          f"at most {bytes_limit} bytes and {token_limit} tokens")
    for token in limits.special_tokens:
        if token in instruction:
            raise ConfigError("instruction", instruction, f"holds the special token {token}, which only the server's "
                              "prompt layout may place (it would add an image slot or end the prompt)")
    if limits.tokenize is not None:
        count = len(limits.tokenize(instruction))
        if count > token_limit:
            raise ConfigError("instruction", instruction, f"is {count} tokens of the model's tokenizer ({size} bytes); "
                              f"at most {token_limit} tokens")
    return instruction


def _dataset(dataset: Any, body: ServedEmbodiment) -> str:
    if dataset is None:
        return body.default_dataset
    if not isinstance(dataset, str) or dataset not in body.datasets:
        raise ConfigError("dataset", dataset, f"the checkpoint's datasets of {body.name}: {', '.join(body.datasets)}")
    return dataset


def _noise(noise: Any, seed: Any, shape: tuple[int, int], max_abs: float = MAX_NOISE_ABS) -> tuple[np.ndarray | None, int | None]:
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
    with np.errstate(over="ignore", invalid="ignore"):  # checked after the cast: the model takes float32
        cast = noise.astype(np.float32)
    if not np.isfinite(cast).all():
        raise ConfigError("noise", "NaN/inf" if not np.isfinite(noise).all() else f"{noise.dtype} beyond float32",
                          f"must be finite as float32, and within |noise| <= {max_abs:g} (a standard-normal draw)")
    peak = float(np.abs(cast).max())
    if peak > max_abs:
        raise ConfigError("noise", f"max |noise| {peak:.4g}", f"must be within |noise| <= {max_abs:g}: the flow starts "
                          "from a standard-normal draw, and far beyond one its actions overflow to NaN")
    return cast, None
