"""Stage II — CPT (continued pretraining): ground the action prior in vision, on everything.

Every parameter trains (VLM, adapter, DiT expert) on the heterogeneous, manipulation-heavy
mixture with images, under ``L = lambda_act * L_act + lambda_vl * L_vl``: the VL samples keep the
backbone's language ability while the action data teaches it what to look at. Initialises from
a T2A checkpoint (or from scratch: pi0's own recipe starts here).

    uvla stage cpt --preset qwen-vla-tiny --init runs/demo/t2a --out runs/demo/cpt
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

STAGE = "cpt"


def main(config: StageConfig, out: str | Path, init: str | None = None, resume: bool = False) -> TrainResult:
    # ---- 1. setup: processes, seeds, the run folder ----------------------------------------
    ctx = init_distributed()
    seed_everything(config.seed + ctx.rank)
    preset = get_preset(config.preset)
    run_dir = prepare_run_dir(out, config, resume, ctx)

    # ---- 2. data: the whole CPT mixture, with images; VL samples feed L_vl -------------------
    mixture = open_mixture_for_preset(config.mixture, preset, stage=STAGE, with_images=True, seed=config.seed,
                                      data_root=config.data_root)
    batches = MixtureLoader(mixture, batch_size=config.batch_size, num_workers=config.num_workers,
                            seed=config.seed, rank=ctx.rank, world_size=ctx.world_size)

    # ---- 3. model and freeze rules: nothing is frozen ------------------------------------------
    model = build_model(preset)
    parent = init_from(model, init, STAGE, config.preset)
    model.configure_stage(freeze_backbone=False, text_only=False)

    # ---- 4. train everything: L = lambda_act L_act + lambda_vl L_vl ------------------------------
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
