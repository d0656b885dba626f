"""Stage II — CPT (continued pretraining): ground the action prior in vision, on everything.

Every parameter trains (VLM, adapter, DiT expert) on the heterogeneous, manipulation-heavy
mixture with images, under ``L = lambda_act * L_act + lambda_vl * L_vl``: the VL samples keep the
backbone's language ability while the action data teaches it what to look at. Initialises from
a T2A checkpoint (or from scratch: pi0's own recipe starts here).

    uvla stage cpt --preset qwen-vla-tiny --init runs/demo/t2a --out runs/demo/cpt
"""

from __future__ import annotations

from pathlib import Path

from unified_vla.training.config import StageConfig
from unified_vla.training.run import StageRun, TrainResult

STAGE = "cpt"


def main(config: StageConfig, out: str | Path, init: str | None = None, resume: bool = False,
         device: str | None = None) -> TrainResult:
    # 1. processes, seeds, the run folder
    run = StageRun.start(STAGE, config, out, resume, device=device)  # device: --device (None: cuda if available)
    # 2. data: the whole CPT mixture with images; its VL samples feed L_vl
    mixture, batches = run.data(with_images=True)
    # 3. model and freeze rules: nothing is frozen; starts from a T2A checkpoint if --init names one
    model = run.model(init, freeze_backbone=False, text_only=False)
    # 4. train everything on L = lambda_act L_act + lambda_vl L_vl
    return run.train(model, mixture, batches)


if __name__ == "__main__":
    from unified_vla.cli.stage import run_script

    run_script(STAGE)
