"""Stage I — T2A (text to action): teach a blank action expert to decompress language into motion.

Freeze the VLM, train only the DiT expert and its adapter, and withhold every image: the
decoder must reconstruct action chunks from the embodiment prompt + instruction alone, which
installs a structured action prior before vision is added (Qwen-VLA report, chapter 7).

    uvla stage t2a --preset qwen-vla-tiny --mixture data_mixtures/t2a.yaml --out runs/demo/t2a
    torchrun --nproc_per_node 2 stages/t2a.py --preset qwen-vla-tiny --out runs/demo/t2a
"""

from __future__ import annotations

from pathlib import Path

from unified_vla.training.config import StageConfig
from unified_vla.training.run import StageRun, TrainResult

STAGE = "t2a"


def main(config: StageConfig, out: str | Path, init: str | None = None, resume: bool = False,
         device: str | None = None) -> TrainResult:
    # 1. processes, seeds, the run folder (an existing run is only ever resumed, never overwritten)
    run = StageRun.start(STAGE, config, out, resume, device=device)  # device: --device (None: cuda if available)
    # 2. data: every action dataset of the mixture, prompt text only — no image is decoded
    mixture, batches = run.data(with_images=False)
    # 3. model and freeze rules: the VLM is frozen and its vision tower is never called;
    #    T2A starts from scratch, so any --init is refused by the lineage rules
    model = run.model(init, freeze_backbone=True, text_only=True)
    # 4. train the DiT expert + adapter on L = L_act; checkpoints every save_every steps
    return run.train(model, mixture, batches)


if __name__ == "__main__":
    from unified_vla.cli.stage import run_script

    run_script(STAGE)
