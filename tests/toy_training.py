"""A model and a resumable loader small enough that ``train_supervised`` runs in milliseconds (fault and time-limit tests)."""

from __future__ import annotations

import torch
from torch import nn


class ToyModel(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.net = nn.Linear(4, 1)

    def compute_loss(self, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        loss = (self.net(batch["x"]) - batch["y"]).pow(2).mean()
        return loss, {"loss": float(loss.detach())}


class ToyBatches:
    """A resumable loader of 4-sample batches; batch ``poison_at`` (0-based) holds a NaN or a huge target."""

    def __init__(self, poison_at: int | None = None, kind: str = "nan") -> None:
        self.position, self.poison_at, self.kind = 0, poison_at, kind

    def stream(self, convert=None):
        while True:
            index = self.position // 4
            generator = torch.Generator().manual_seed(index)
            x = torch.randn(4, 4, generator=generator)
            y = x.sum(dim=1, keepdim=True)
            if index == self.poison_at:
                if self.kind == "nan":
                    x[0, 0] = float("nan")
                else:
                    y = y * 1e5
            self.position += 4
            yield {"x": x, "y": y, "action_mask": torch.ones(4, 1, 1)}

    def datasets_of(self, end: int) -> list[str]:
        return ["arm", "bad_nav", "arm", "arm"] if end // 4 - 1 == self.poison_at else ["arm"] * 4

    def state_dict(self) -> dict:
        return {"position": self.position}

    def load_state_dict(self, state: dict) -> None:
        self.position = state["position"]


def toy_config(**changes):
    """A valid t2a stage config for the toy loop (10 steps, a checkpoint every 2), with ``changes`` over it."""
    from unified_vla.training.config import validate_stage_config

    data = {"stage": "t2a", "preset": "qwen-vla-tiny", "mixture": "unused.yaml", "steps": 10, "batch_size": 4,
            "lr": 1e-2, "log_every": 1, "save_every": 2, "keep_last": 2, **changes}
    return validate_stage_config(data, source="test")


def toy_train(run_dir, lineage, batches=None, resume: bool = False, **changes):
    """The real supervised loop (``train_supervised``) on the toy model, in ``run_dir``, one process."""
    from unified_vla.training.distributed import DistContext
    from unified_vla.training.run import train_supervised

    model = ToyModel()
    run_dir.mkdir(parents=True, exist_ok=True)
    return train_supervised(stage="t2a", config=toy_config(**changes), run_dir=run_dir, model=model, wrapped=model,
                            batches=ToyBatches() if batches is None else batches, to_model_batch=lambda b: b,
                            lineage=lineage, ctx=DistContext(), resume=resume, progress=False)
