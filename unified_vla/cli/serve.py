"""``uvla serve CHECKPOINT``: a trained policy behind openpi's websocket protocol (docs/serving.md).

    uvla serve runs/sft --port 8000                # then, on the robot: examples/serve_client.py
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import typer

from unified_vla.cli._common import console, user_errors
from unified_vla.training.config import MAX_THREADS
from unified_vla.devices import resolve_device
from unified_vla.errors import ConfigError


@user_errors
def serve_command(
    checkpoint: Path = typer.Argument(..., help="A checkpoint folder or a run folder (its newest checkpoint)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Interface to bind (0.0.0.0 exposes the policy to the network: set --api-key)."),
    port: int = typer.Option(8000, "--port", help="TCP port (0: any free one; the URL is printed)."),
    num_steps: int | None = typer.Option(None, "--num-steps", help="Flow integration steps (default: the preset's)."),
    dataset: str | None = typer.Option(None, "--dataset", help="Whose stats un-normalise actions when a request names none (default: the embodiment's dataset)."),
    batch_window_ms: float = typer.Option(5.0, "--batch-window-ms", help="How long the first queued request waits for others to batch with (closed early once every client has one queued)."),
    max_batch: int = typer.Option(16, "--max-batch", help="Requests per predict_batch call at most."),
    api_key: str | None = typer.Option(None, "--api-key", envvar="UVLA_API_KEY", help="Require 'Authorization: Api-Key KEY' on connect (openpi-client's api_key=)."),
    device: str | None = typer.Option(None, "--device", help="cuda, cuda:N, cpu, mps or auto (default: auto, cuda if available, else cpu)."),
    threads: int | None = typer.Option(None, "--threads", min=1, max=MAX_THREADS, help="torch intra-op threads (default: torch's)."),
    no_ema: bool = typer.Option(False, "--no-ema", help="Serve the raw weights, not the EMA ones."),
    no_verify: bool = typer.Option(False, "--no-verify", help="Load the checkpoint even if its files differ from the sha256 its save recorded, or it predates that record."),
) -> None:
    """Serve a checkpoint over websockets (openpi's protocol): metadata on connect, actions per observation."""
    import torch

    if num_steps is not None and num_steps < 1:
        raise ConfigError("--num-steps", num_steps, "must be >= 1")
    if not 0 <= port <= 65535:
        raise ConfigError("--port", port, "must be within 0..65535")
    device = resolve_device(device)  # before the checkpoint loads: a missing GPU is known at once
    if threads is not None:
        torch.set_num_threads(threads)
    from unified_vla.policy import Policy
    from unified_vla.serving.server import PolicyServer

    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)  # its per-handshake lines repeat ours
    policy = Policy.from_checkpoint(checkpoint, use_ema=not no_ema, num_steps=num_steps, device=device,
                                    verify=not no_verify)
    server = PolicyServer(policy, host=host, port=port, default_dataset=dataset, batch_window_ms=batch_window_ms,
                          max_batch=max_batch, api_key=api_key)

    def ready(url: str) -> None:
        meta = server.metadata
        console.print(f"uvla serve: {meta['preset']} {meta['stage']} step {meta['step']} "
                      f"({', '.join(meta['embodiments'])}) on {device} at {url}", soft_wrap=True)
        sys.stdout.flush()  # a supervising process (tests, the bench) reads the URL from this line

    server.serve_forever(ready)

