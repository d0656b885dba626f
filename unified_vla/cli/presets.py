"""``uvla presets [show NAME [--plan --gpus N --gpu-memory GIB] [--json]]``: the validated model presets,
one preset's parameter breakdown, and its training memory plan (``unified_vla.training.memory_plan``)."""

from __future__ import annotations

import json

import typer
import yaml
from rich.markup import escape
from rich.syntax import Syntax
from rich.table import Table

from unified_vla.cli._common import console, user_errors
from unified_vla.errors import ConfigError
from unified_vla.presets import DEFAULT_PRESET, get_preset, preset_names

app = typer.Typer(help="Model presets: the Qwen-VLA and pi0 designs at tiny / small / full sizes.")


@app.callback(invoke_without_command=True)
@user_errors
def list_presets(ctx: typer.Context) -> None:
    """List the presets (or `uvla presets show NAME` for one)."""
    if ctx.invoked_subcommand is None:
        console.print(presets_table())


def presets_table() -> Table:
    table = Table(title="Presets", title_justify="left")
    for column in ("name", "backbone", "expert", "H", "K", "norm", "description"):
        table.add_column(column)
    for name in preset_names():
        preset = get_preset(name)
        b, e = preset.backbone, preset.expert
        table.add_row(
            name + (" (default)" if name == DEFAULT_PRESET else ""),
            f"{b.architecture} d={b.text_hidden_size} L={b.text_layers}",
            f"{e.architecture} d={e.width} L={e.depth}" + (" cached-ctx" if e.context_cached else ""),
            str(preset.action.horizon), str(preset.action.action_dim), preset.action.normalization,
            escape(preset.description),
        )
    return table


@app.command()
@user_errors
def show(
    name: str = typer.Argument(..., help="Preset name, e.g. qwen-vla-tiny."),
    params: bool = typer.Option(True, "--params/--no-params", help="Count parameters on the meta device."),
    plan: bool = typer.Option(False, "--plan", help="Print the memory plan of the preset's training stages per GPU "
                              "(DDP and FSDP2 full sharding) at the shipped stage configs' batch."),
    gpus: int = typer.Option(8, "--gpus", help="GPUs the plan shares the run over (>= 1)."),
    gpu_memory: float = typer.Option(80.0, "--gpu-memory", help="Memory of one GPU in GiB (the plan says what fits)."),
    params_dtype: str = typer.Option("fp32", "--params-dtype", help="The plan's VLM parameter dtype: fp32 or bf16 "
                                     "(the expert stays fp32)."),
    as_json: bool = typer.Option(False, "--json", help="One JSON document instead of tables."),
) -> None:
    """Print one preset's every field and its parameter breakdown (meta device, no weights); --plan adds its memory plan."""
    preset = get_preset(name)
    if plan:  # bad options fail before the meta build
        from unified_vla.models.backbone import resolve_params_dtype
        from unified_vla.training.memory_plan import check_plan_options

        check_plan_options(gpus, gpu_memory)
        try:
            resolve_params_dtype(params_dtype)
        except ConfigError as err:
            raise ConfigError("--params-dtype", params_dtype, err.allowed) from None
    memory = None
    if plan:
        from unified_vla.training.memory_plan import memory_plan

        memory = memory_plan(preset, gpus, gpu_memory, params_dtype=params_dtype)
    if as_json:
        document = {"preset": preset.model_dump()}
        if params:
            from unified_vla.models.param_report import parameter_breakdown

            document["parameters"] = [{"component": r.component, "ours": r.ours, "paper": r.paper}
                                      for r in parameter_breakdown(preset)]
        if memory is not None:
            document["plan"] = memory.to_json()
        typer.echo(json.dumps(document, indent=2))
        return
    console.print(Syntax(yaml.safe_dump(preset.model_dump(), sort_keys=False), "yaml", theme="ansi_dark"))
    if params:
        console.print(parameter_table(name))
    if memory is not None:
        for table in plan_tables(memory):
            console.print(table)


PLAN_ROWS = ("params", "grads", "grad_buckets", "optimizer", "ema", "gathered_params", "unsharded_grads",
             "activations", "reserve")


def plan_tables(memory) -> list[Table]:
    """Per stage: the activations of one sample by stack, then the per-GPU bytes under DDP and FSDP2."""
    tables = []
    for stage in memory.stages:
        per_sample = Table(title=f"{memory.preset} {stage.stage}: activations of one sample", title_justify="left",
                           caption=f"{memory.assumptions['views']} views, {memory.assumptions['text_tokens']} text tokens, "
                                   f"{stage.activation_bytes} bytes per value; GiB = layers x tokens x hidden x factor x bytes",
                           caption_justify="left")
        for column, justify in (("stack", "left"), ("layers", "right"), ("tokens", "right"), ("hidden", "right"),
                                ("factor", "right"), ("GiB", "right"), ("factor from", "left")):
            per_sample.add_column(column, justify=justify)
        for term in stage.activations_per_sample:
            per_sample.add_row(term.component, str(term.layers), str(term.tokens), str(term.hidden), f"{term.values:.1f}",
                               _gib(term.bytes), escape(term.source.split(":")[0]))
        per_sample.add_row("per sample", "", "", "", "", _gib(stage.activation_bytes_per_sample), "")
        tables.append(per_sample)
        table = Table(title=f"{memory.preset} {stage.stage}: GiB per GPU", title_justify="left",
                      caption=f"{memory.gpus} GPUs of {memory.gpu_memory_gib:g} GiB; batch {stage.batch_size} per GPU "
                              f"(x{stage.grad_accum} accumulation); {_human(stage.trainable_params)} trainable; "
                              f"params {memory.params_dtype}", caption_justify="left")
        for column, justify in (("", "left"), ("DDP", "right"), ("FSDP2 full shard", "right")):
            table.add_column(column, justify=justify)
        ddp, fsdp = stage.ddp, stage.fsdp2
        for row in PLAN_ROWS:
            label = f"activations ({stage.batch_size} x per sample)" if row == "activations" else row.replace("_", " ")
            table.add_row(label, _gib(ddp.rows[row]) if row in ddp.rows else "-", _gib(fsdp.rows[row]) if row in fsdp.rows else "-")
        table.add_row("total", _gib(ddp.total), _gib(fsdp.total))
        table.add_row(f"fits in {memory.gpu_memory_gib:g} GiB", _yes(ddp.fits), _yes(fsdp.fits))
        table.add_row("largest batch that fits", str(ddp.max_batch), str(fsdp.max_batch))
        tables.append(table)
    return tables


def _gib(n: int) -> str:
    return f"{n / 2**30:.2f}"


def _yes(fits: bool) -> str:
    return "yes" if fits else "NO"


def parameter_table(name: str) -> Table:
    from unified_vla.models.param_report import (
        parameter_breakdown,  # heavy: torch + transformers
    )

    table = Table(title=f"Parameters of {name} (counted on the meta device)", title_justify="left")
    for column, justify in (("component", "left"), ("ours", "right"), ("paper", "right"), ("diff", "right")):
        table.add_column(column, justify=justify)
    for row in parameter_breakdown(get_preset(name)):
        diff = "" if row.deviation is None else f"{row.deviation:+.1%}"
        table.add_row(row.component, _human(row.ours), "" if row.paper is None else _human(row.paper), diff)
    return table


def _human(n: float) -> str:
    for unit, scale in (("B", 1e9), ("M", 1e6), ("k", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g}{unit}" if n < 100 * scale else f"{n / scale:.4g}{unit}"
    return str(int(n))
