"""``uvla stage {t2a,cpt,sft,rl}``: run one training stage (single-process or ``--nproc N`` via torchrun).

The same options parse ``python stages/<stage>.py ...`` and ``torchrun ... stages/<stage>.py ...``
(see ``run_script``), so a stage behaves identically however it is launched.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import typer
from rich.markup import escape

from unified_vla.cli._common import console, user_errors
from unified_vla.errors import ConfigError
from unified_vla.presets import DEFAULT_PRESET
from unified_vla.training.stage_scripts import STAGES_DIR, load_stage_module

STAGES = ("t2a", "cpt", "sft")

app = typer.Typer(help="Run a training stage: t2a -> cpt -> sft -> rl.", no_args_is_help=True)


def resolve_config(stage: str, preset: str, config: Path | None, mixture: str | None,
                   branch: str | None, sets: list[str]):
    """The stage config: the shipped one for (preset, stage) or ``--config``, then the overrides."""
    from unified_vla.training.config import load_stage_config, parse_overrides, shipped_stage_config

    overrides = parse_overrides(sets)
    if branch is not None:
        if stage != "sft":
            raise ConfigError("--branch", branch, f"only the SFT stage has branches (this is {stage})")
        overrides["branch"] = branch
        if mixture is None:
            mixture = load_stage_module("sft").BRANCH_MIXTURES.get(branch)
    if mixture is not None:
        overrides["mixture"] = mixture
    if config is None:
        return shipped_stage_config(stage, preset, overrides)
    return check_preset(load_stage_config(config, overrides, preset=preset), preset, config)


def check_preset(resolved, preset: str, path: Path):
    if resolved.preset != preset:
        raise ConfigError("--preset", preset, f"but the config {path} is for preset '{resolved.preset}'")
    return resolved


def _stage_command(stage: str):
    @user_errors
    def command(
        out: Path = typer.Option(..., "--out", help="Run folder: config, metrics, TensorBoard events, checkpoints."),
        preset: str = typer.Option(DEFAULT_PRESET, "--preset", help="Model preset (uvla presets)."),
        config: Path | None = typer.Option(None, "--config", help="Stage config YAML (default: the shipped stages/configs/SIZE/STAGE.yaml of the preset's size)."),
        mixture: str | None = typer.Option(None, "--mixture", help="Data mixture YAML (default: the config's)."),
        init: str | None = typer.Option(None, "--init", help="Checkpoint or run folder of an earlier stage to start from."),
        resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its newest complete checkpoint."),
        branch: str | None = typer.Option(None, "--branch", help="multitask | teleop (the SFT branch).",
                                          hidden=stage != "sft"),  # still parsed there, to refuse it in one line
        sets: list[str] = typer.Option([], "--set", help="Override a config field, e.g. --set steps=200 (repeatable)."),
        nproc: int = typer.Option(1, "--nproc", min=1, help="Data-parallel processes (torchrun, gloo on CPU)."),
        no_verify: bool = typer.Option(False, "--no-verify", help="Load --init / --resume checkpoints even if their files differ from the sha256 their save recorded, or they predate that record."),
        device: str = typer.Option("auto", "--device", help="cuda, cuda:N, cpu or auto (cuda if available, else cpu); with --nproc each process takes cuda:LOCAL_RANK (nccl)."),
    ) -> None:
        from unified_vla.devices import resolve_device

        resolve_device(device)  # refused in one line before the config, the data or the model is read
        resolved = resolve_config(stage, preset, config, mixture, branch, sets)
        if nproc > 1 and "WORLD_SIZE" not in os.environ:
            from unified_vla.data.mixture import load_mixture

            # a mixture that does not validate is refused here in one line, not once per process under
            # torchrun's own traceback
            load_mixture(resolved.mixture)
            _launch_torchrun(stage, nproc, {"out": out, "preset": preset, "config": config, "mixture": mixture,
                                            "init": init, "resume": resume, "branch": branch, "set": sets,
                                            "no-verify": no_verify, "device": device})
        if int(os.environ.get("RANK", "0")) == 0:
            for note in chunk_notes(resolved):
                console.print(f"note: {escape(note)}", soft_wrap=True)
        from unified_vla.training.checkpoint import verification

        with verification(not no_verify):
            result = load_stage_module(stage).main(resolved, out, init=init, resume=resume, device=device)
        if int(os.environ.get("RANK", "0")) == 0:
            console.print(f"[bold green]{stage}[/] done: step {result.step}, loss {result.final_loss:.4f}, "
                          f"checkpoint {result.checkpoint}")

    command.__doc__ = {
        "t2a": "T2A: train the DiT expert + adapter from prompt text only; the VLM is frozen, no image is encoded.",
        "cpt": "CPT: train everything on the mixture with images, L = lambda_act L_act + lambda_vl L_vl.",
        "sft": "SFT: fine-tune everything, --branch multitask (balanced) or teleop (one embodiment).",
    }[stage]
    return command


def chunk_notes(resolved) -> list[str]:
    """``prompt.chunk_note`` for each embodiment this stage trains (its mixture's datasets of the stage), before
    the model is built: a prompt asking 50 steps of a 16-step preset trains 16, and says so here. Best effort:
    a mixture or dataset that does not open is left to the stage, which names what is wrong."""
    import json

    from unified_vla.cli.prompt import chunk_note
    from unified_vla.data.mixture import load_mixture
    from unified_vla.embodiment import load_embodiment
    from unified_vla.presets import get_preset

    try:
        spec, _ = load_mixture(resolved.mixture)
        preset = get_preset(resolved.preset)
    except ConfigError:
        return []
    root = Path(resolved.data_root) if resolved.data_root else Path.cwd()
    notes, seen = [], set()
    for entry in spec.datasets:
        if entry.loss != "action" or resolved.stage not in entry.stages:
            continue
        name = entry.embodiment
        if name is None:  # recorded in the dataset's info.json, if it is there yet
            path = Path(entry.path) if Path(entry.path).is_absolute() else root / entry.path
            try:
                name = json.loads((path / "meta" / "info.json").read_text()).get("uvla_embodiment")
            except (OSError, ValueError):
                name = None
        if not isinstance(name, str) or name in seen:
            continue
        seen.add(name)
        try:
            note = chunk_note(load_embodiment(name), preset)
        except ConfigError:
            continue
        if note:
            notes.append(note)
    return notes


def _launch_torchrun(stage: str, nproc: int, options: dict) -> None:
    """Run the same stage as ``torchrun --nproc_per_node N stages/<stage>.py <options>``."""
    args: list[str] = []
    for name, value in options.items():
        flag = "--" + name
        if value is None or value is False:
            continue
        if value is True:
            args.append(flag)
        elif isinstance(value, list):
            for item in value:
                args += [flag, str(item)]
        else:
            args += [flag, str(value)]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}",
           str(STAGES_DIR / f"{stage}.py"), *args]
    raise typer.Exit(subprocess.call(cmd))


RL_DEVICE_KINDS = ("cpu", "cuda")  # the RL stage's (its rollouts, update and evaluation are checked on these)


def rl_device(device: str, nproc: int) -> str:
    """``uvla stage rl --device`` (cpu | cuda | cuda:N | auto) checked before the checkpoint loads
    (``unified_vla.devices.resolve_device``), and against ``--nproc``: one GPU a process, each ``cuda:LOCAL_RANK``.
    ``auto`` is cuda when there is a GPU for every process, else cpu."""
    import torch

    from unified_vla.devices import AUTO, resolve_device

    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if device == AUTO:
        return "cuda" if count >= nproc else "cpu"
    chosen = resolve_device(device, kinds=RL_DEVICE_KINDS)
    if chosen.startswith("cuda") and nproc > 1:
        if chosen != "cuda":
            raise ConfigError("--device", device, "with --nproc each process takes cuda:LOCAL_RANK: pass --device cuda")
        if count < nproc:
            raise ConfigError("--device", device, f"--nproc {nproc} needs {nproc} GPUs (one a process); this machine "
                              f"has {count}")
    return chosen


def resolve_rl_config(preset: str, config: Path | None, env: str | None, num_envs: int | None, sets: list[str]):
    """The RL config: the shipped one for the preset or ``--config``, then ``--env`` / ``--num-envs`` / ``--set``."""
    from unified_vla.rl.config import load_rl_config, shipped_rl_config
    from unified_vla.training.config import parse_overrides

    overrides = parse_overrides(sets)
    if env is not None:
        overrides["env"] = env
    if num_envs is not None:
        overrides["num_envs"] = num_envs
    if config is None:
        return shipped_rl_config(preset, overrides)
    return check_preset(load_rl_config(config, overrides, preset=preset), preset, config)


def _rl_command():
    @user_errors
    def command(
        out: Path = typer.Option(..., "--out", help="Run folder: config, metrics, evaluations, checkpoints (model + value head)."),
        init: str | None = typer.Option(None, "--init", help="SFT (or earlier) checkpoint or run folder: the actor and its normalisation stats."),
        env: str | None = typer.Option(None, "--env", help="Suite env id to fine-tune in (default: the config's), e.g. uvla/MobileNav-v0."),
        preset: str = typer.Option(DEFAULT_PRESET, "--preset", help="Model preset (uvla presets); must be the --init checkpoint's."),
        config: Path | None = typer.Option(None, "--config", help="RL config YAML (default: the shipped stages/configs/SIZE/rl.yaml of the preset's size)."),
        num_envs: int | None = typer.Option(None, "--num-envs", min=1, help="Parallel rollout envs (default: the config's num_envs)."),
        resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its newest complete checkpoint "
                                    "(with a larger --set iterations=N: extend it to N)."),
        sets: list[str] = typer.Option([], "--set", help="Override a config field, e.g. --set lr=1e-5 --set noise_level=0.3 (repeatable; fields in the config YAML)."),
        nproc: int = typer.Option(1, "--nproc", min=1, help="Processes (torchrun), each with --num-envs envs of its own; the PPO update is one process's on all their rollouts."),
        device: str = typer.Option("auto", "--device", help="cpu, cuda, cuda:N or auto (cuda when there is a GPU for each process, else cpu); with --nproc each process takes cuda:LOCAL_RANK (nccl)."),
        no_verify: bool = typer.Option(False, "--no-verify", help="Load --init / --resume checkpoints even if their files differ from the sha256 their save recorded, or they predate that record."),
    ) -> None:
        """RL: PPO on the flow policy in sim (VLM frozen; DiT actor + stop-gradient value head), from an SFT checkpoint."""
        from unified_vla.training.checkpoint import load_checkpoint, verification

        resolved = resolve_rl_config(preset, config, env, num_envs, sets)
        device = rl_device(device, int(os.environ.get("WORLD_SIZE", nproc)))
        if nproc > 1 and "WORLD_SIZE" not in os.environ:
            _launch_torchrun("rl", nproc, {"out": out, "init": init, "env": env, "preset": preset, "config": config,
                                           "num-envs": num_envs, "resume": resume, "set": sets, "device": device,
                                           "no-verify": no_verify})
        init_path = init
        with verification(not no_verify):
            if init_path is None and resume:  # a resumed run finds its parent in its own lineage
                init_path = load_checkpoint(out)[0].lineage.parent["path"]
            result = load_stage_module("rl").main(resolved, out, init=init_path, resume=resume, device=device)
        if int(os.environ.get("RANK", "0")) != 0:
            return
        last = result.evaluations[-1] if result.evaluations else None
        score = f", eval success {last['success_rate']:.0%} at iteration {last['iteration']}" if last else ""
        console.print(f"[bold green]rl[/] done: iteration {result.step}{score}, checkpoint {result.checkpoint}")

    return command


for _stage in STAGES:
    app.command(_stage)(_stage_command(_stage))
app.command("rl")(_rl_command())


def run_script(stage: str) -> None:
    """Entry point of ``python stages/<stage>.py ...`` (also what torchrun launches)."""
    single = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    single.command()(_rl_command() if stage == "rl" else _stage_command(stage))
    single()
