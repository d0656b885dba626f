"""A robot-side client of ``uvla serve``, with nothing of unified_vla installed: only ``openpi-client``.

    uvla serve runs/sft --port 8000                                  # on the GPU box
    python examples/serve_client.py --host 127.0.0.1 --port 8000     # on the robot

It reads the server's metadata (which embodiments, cameras, state channels, chunk size and action
units this checkpoint serves), sends one observation per decision and executes the first actions
of each chunk before asking again -- the receding horizon ``uvla eval`` uses. Replace ``camera_image``
and ``read_state`` / ``execute`` with your robot's; the random frames here only exercise the wire.

    pip install --no-deps openpi-client==0.1.2 && pip install msgpack websockets numpy
"""

from __future__ import annotations

import argparse

import numpy as np
from openpi_client.websocket_client_policy import WebsocketClientPolicy


def camera_image(view: str, rng: np.random.Generator) -> np.ndarray:
    """Your camera's RGB frame for ``view``: uint8 [H, W, 3], each side at most the metadata's limits["max_image_side"] (the server resizes it to the model's)."""
    return rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)


def read_state(num_channels: int) -> np.ndarray:
    """Your robot's proprio in native units, in the order of the metadata's ``state_channels``."""
    return np.zeros(num_channels)


def execute(action: np.ndarray, channels: list[dict]) -> None:
    """Send one action (native units, the metadata's ``action_channels`` order) to your controller."""
    print("  " + ", ".join(f"{c['name']}={value:+.3f} {c['unit']}" for c, value in zip(channels, action)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--api-key", default=None, help="the server's --api-key, if it has one")
    parser.add_argument("--embodiment", default=None, help="default: the first one the server serves")
    parser.add_argument("--instruction", default="go to the red door")
    parser.add_argument("--decisions", type=int, default=3)
    parser.add_argument("--execute-steps", type=int, default=4, help="actions executed per chunk before re-planning")
    args = parser.parse_args()

    client = WebsocketClientPolicy(args.host, args.port, api_key=args.api_key)
    meta = client.get_server_metadata()
    name = args.embodiment or next(iter(meta["embodiments"]))
    body = meta["embodiments"][name]
    print(f"{meta['preset']} ({meta['stage']}, step {meta['step']}, lineage {meta['lineage_sha256'][:12]}): "
          f"{name}, cameras {body['cameras']}, {body['chunk_steps']} actions per chunk at {body['fps']} Hz")
    rng = np.random.default_rng(0)
    for decision in range(args.decisions):
        observation = {
            "embodiment": name,
            "instruction": args.instruction,
            "images": {view: camera_image(view, rng) for view in body["cameras"]},
            "state": read_state(len(body["state_channels"])),
            # "seed": 0,  # optional: the same request, the same actions
        }
        try:
            reply = client.infer(observation)  # {"actions": float64 [chunk_steps, c], "server_timing": {...}}
        except RuntimeError as err:  # a refused request: the message names the field and its value
            raise SystemExit(str(err)) from None
        timing = reply["server_timing"]
        print(f"decision {decision}: {reply['actions'].shape} actions, infer {timing['infer_ms']:.1f} ms "
              f"(batch of {timing['batch_size']})")
        for action in reply["actions"][: args.execute_steps]:
            execute(action, body["action_channels"])


if __name__ == "__main__":
    main()
