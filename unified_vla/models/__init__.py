"""The models: a prompted VLM backbone + a flow-matching action expert, in two designs.

LeRobot's trio is kept apart: ``configuration`` (preset -> ``transformers`` configs),
``flow_vla`` (the flow-matching logic both designs share), ``qwen_vla_model`` + ``dit_expert`` and
``pi0_model`` (the two designs), ``modeling`` (build or load one), ``processing`` (samples -> batch).
``backbone`` builds or loads the VLM, ``tokenizer`` ships the project's own tokenizer for the
random-init sizes, ``sampling`` holds the flow-matching time density and the Euler sampler,
``policy`` turns an observation into a native action chunk, ``param_report`` counts parameters
on the meta device, and ``fake`` makes the fixed mixed-embodiment batch tests and benches use.

Nothing is imported here: ``import unified_vla.models`` stays cheap (no torch / transformers).
Start from ``unified_vla.models.modeling.build_model`` (its module docstring lists the API).
"""
