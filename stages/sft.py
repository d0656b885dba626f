"""Stage III — SFT: specialise the generalist, either across tasks or onto one robot.

``--branch multitask`` fine-tunes on the balanced multitask mixture; ``--branch teleop`` on one
target embodiment's teleoperation data (the mixture names it). Every parameter trains, with
images. Initialises from a CPT checkpoint (T2A is accepted too, for ablations).

    uvla stage sft --branch multitask --preset qwen-vla-tiny --init runs/demo/cpt --out runs/demo/sft
"""

from __future__ import annotations

from pathlib import Path

from unified_vla.data.loader import MixtureLoader, open_mixture_for_preset
from unified_vla.models.modeling import build_model
from unified_vla.presets import get_preset
from unified_vla.training.batches import batch_converter
from unified_vla.training.config import StageConfig
from unified_vla.training.distributed import init_distributed, shutdown, wrap_model
from unified_vla.training.lineage import Lineage
from unified_vla.training.run import TrainResult, init_from, prepare_run_dir, train_supervised
from unified_vla.training.seeding import seed_everything

STAGE = "sft"
BRANCH_MIXTURES = {"multitask": "data_mixtures/sft-multitask.yaml", "teleop": "data_mixtures/sft-teleop.yaml"}


def main(config: StageConfig, out: str | Path, init: str | None = None, resume: bool = False) -> TrainResult:
    # ---- 1. setup: processes, seeds, the run folder ----------------------------------------
    ctx = init_distributed()
    seed_everything(config.seed + ctx.rank)
    preset = get_preset(config.preset)
    run_dir = prepare_run_dir(out, config, resume, ctx)

    # ---- 2. data: the branch's mixture (balanced multitask, or one embodiment), with images ----
    mixture = open_mixture_for_preset(config.mixture, preset, stage=STAGE, with_images=True, seed=config.seed,
                                      data_root=config.data_root)
    if config.branch == "teleop" and len({s.embodiment.name for s in mixture.sources if s.embodiment}) != 1:
        from unified_vla.errors import ConfigError

        raise ConfigError("mixture", config.mixture, "the teleop branch trains on exactly one embodiment's data")
    batches = MixtureLoader(mixture, batch_size=config.batch_size, num_workers=config.num_workers,
                            seed=config.seed, rank=ctx.rank, world_size=ctx.world_size)

    # ---- 3. model and freeze rules: nothing is frozen ------------------------------------------
    model = build_model(preset)
    parent = init_from(model, init, STAGE, config.preset)
    model.configure_stage(freeze_backbone=False, text_only=False)

    # ---- 4. fine-tune everything --------------------------------------------------------------
    lineage = Lineage.for_run(STAGE, preset, parent, config, mixture)
    result = train_supervised(stage=STAGE, config=config, run_dir=run_dir, model=model,
                              wrapped=wrap_model(model, ctx, config.distributed), batches=batches,
                              to_model_batch=batch_converter(model.processor(), config.seed), lineage=lineage,
                              ctx=ctx, resume=resume)
    shutdown(ctx)
    return result


if __name__ == "__main__":
    from unified_vla.cli.stage import run_script

    run_script(STAGE)
