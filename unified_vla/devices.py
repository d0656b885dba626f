"""Which torch device a command runs on: ``--device cuda|cpu|auto`` (also ``cuda:N``, ``mps``) for stages, eval and serve.

Checked before anything heavy loads, because torch only notices at ``model.to(device)``: a RuntimeError "Expected
one of cpu, cuda, ..." for a typo, "Found no NVIDIA driver" or "Torch not compiled with CUDA enabled" without a
GPU, as a traceback after the checkpoint or the dataset had loaded. One line naming ``--device`` and the value instead.
"""

from __future__ import annotations

from unified_vla.errors import ConfigError

AUTO = "auto"
DEVICE_KINDS = ("cpu", "cuda", "mps")


def resolve_device(device: str | None, field: str = "--device", kinds: tuple[str, ...] = DEVICE_KINDS) -> str:
    """The device to run on: ``None`` or ``"auto"`` -> cuda if available, else cpu; otherwise ``device`` itself,
    refused in one line (a ``ConfigError`` on ``field``) unless it is a torch device of one of ``kinds`` that this
    machine has."""
    import torch

    if device is None or device == AUTO:
        return "cuda" if torch.cuda.is_available() else "cpu"
    named = ", ".join(kind + (", cuda:N" if kind == "cuda" else "") for kind in kinds)
    listed = f"{named} or {AUTO}"
    try:
        parsed = torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        raise ConfigError(field, device, f"is not a torch device; one of: {listed}") from None
    if parsed.type not in kinds:
        raise ConfigError(field, device, f"this command runs on {listed}")
    if parsed.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            why = "torch was built without CUDA" if torch.version.cuda is None else "torch sees no GPU or driver"
            raise ConfigError(field, device, f"no CUDA GPU is available here ({why}); use {field} cpu, "
                              f"or {field} {AUTO} (cuda when there is one, else cpu)")
        if parsed.index is not None and parsed.index >= count:
            raise ConfigError(field, device, f"this machine has {count} CUDA device{'s' if count > 1 else ''} "
                              f"(cuda:0{f'..cuda:{count - 1}' if count > 1 else ''})")
    if parsed.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(field, device, f"MPS (Apple GPU) is not available here; use {field} cpu")
    return device


def rank_device(device: str, local_rank: int) -> str:
    """A torchrun process's own device: ``cuda`` -> ``cuda:LOCAL_RANK`` (one GPU per process); others unchanged."""
    return f"cuda:{local_rank}" if device == "cuda" else device
