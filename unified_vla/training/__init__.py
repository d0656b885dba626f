"""Shared machinery of the stage scripts: optimiser and schedule, checkpoints with lineage,
seeding, metrics logging and distributed setup. Stage scripts in ``stages/`` compose these;
nothing here knows which stage is running."""
