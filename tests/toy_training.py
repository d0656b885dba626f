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
