"""Stage III — SFT: specialise the generalist, either across tasks or onto one robot.

``--branch multitask`` fine-tunes on the balanced multitask mixture; ``--branch teleop`` on one
target embodiment's teleoperation data (the mixture names it). Every parameter trains, with
images. Initialises from a CPT checkpoint (T2A is accepted too, for ablations).

    uvla stage sft --branch multitask --preset qwen-vla-tiny --init runs/demo/cpt --out runs/demo/sft
"""

from __future__ import annotations

from pathlib import Path

from unified_vla.errors import ConfigError
from unified_vla.training.config import StageConfig
from unified_vla.training.run import StageRun, TrainResult

STAGE = "sft"
BRANCH_MIXTURES = {"multitask": "data_mixtures/sft-multitask.yaml", "teleop": "data_mixtures/sft-teleop.yaml"}


def main(config: StageConfig, out: str | Path, init: str | None = None, resume: bool = False,
         device: str | None = None) -> TrainResult:
    # 1. processes, seeds, the run folder
    run = StageRun.start(STAGE, config, out, resume, device=device)  # device: --device (None: cuda if available)
    # 2. data: the branch's mixture (balanced multitask, or one embodiment's teleop data), with images
    mixture, batches = run.data(with_images=True)
    if config.branch == "teleop" and len({s.embodiment.name for s in mixture.sources if s.embodiment}) != 1:
        raise ConfigError("mixture", config.mixture, "the teleop branch trains on exactly one embodiment's data")
    # 3. model and freeze rules: nothing is frozen; starts from the --init checkpoint (CPT, or T2A)
    model = run.model(init, freeze_backbone=False, text_only=False)
    # 4. fine-tune everything
    return run.train(model, mixture, batches)


if __name__ == "__main__":
    from unified_vla.cli.stage import run_script

    run_script(STAGE)
