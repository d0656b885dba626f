"""Data: LeRobot datasets and vision-language data -> unified samples, mixtures, the loader.

Layers, bottom up: ``stats`` (per-dataset channel statistics), ``writer`` (LeRobot datasets in
the layout ``uvla collect`` writes), ``dataset`` (one dataset -> unified samples),
``vl_data`` / ``human_hands`` (generators of auxiliary datasets), ``mixture`` (YAML schema and
the seeded resumable sampler), ``collate`` and ``loader`` (batches for the trainer).

Heavy imports (torch, lerobot, datasets) happen inside the modules that need them, so importing
this package is cheap.
"""
