"""Stage I — T2A (text to action): teach a blank action expert to decompress language into motion.

Freeze the VLM, train only the DiT expert and its adapter, and withhold every image: the
decoder must reconstruct action chunks from the embodiment prompt + instruction alone, which
installs a structured action prior before vision is added (Qwen-VLA report, chapter 7).

    uvla stage t2a --preset qwen-vla-tiny --mixture data_mixtures/t2a.yaml --out runs/demo/t2a
    torchrun --nproc_per_node 2 stages/t2a.py --preset qwen-vla-tiny --out runs/demo/t2a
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

STAGE = "t2a"


def main(config: StageConfig, out: str | Path, init: str | None = None, resume: bool = False) -> TrainResult:
    # ---- 1. setup: processes, seeds, the run folder ----------------------------------------
    ctx = init_distributed()
    seed_everything(config.seed + ctx.rank)
    preset = get_preset(config.preset)
    run_dir = prepare_run_dir(out, config, resume, ctx)

    # ---- 2. data: every action dataset of the mixture, prompt text only (no image decoded) ---
    mixture = open_mixture_for_preset(config.mixture, preset, stage=STAGE, with_images=False, seed=config.seed,
                                      data_root=config.data_root)
    batches = MixtureLoader(mixture, batch_size=config.batch_size, num_workers=config.num_workers,
                            seed=config.seed, rank=ctx.rank, world_size=ctx.world_size)

    # ---- 3. model and freeze rules: VLM frozen, vision tower never called -------------------
    model = build_model(preset)
    parent = init_from(model, init, STAGE, config.preset)  # T2A starts from scratch: any --init is refused
    model.configure_stage(freeze_backbone=True, text_only=True)

    # ---- 4. train: DiT expert + adapter, L = L_act ---------------------------------------------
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
