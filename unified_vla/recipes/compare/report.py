"""A comparison's results: ``results.json`` (everything measured), ``report.md`` (one table) and the plots.

Numbers per preset, over its training seeds:
- params: counted on the loaded SFT model (tied tensors once); train time: wall-clock of its stage runs, summed over
  the chain, mean over seeds; samples/s: the training loop's throughput (samples over loop time, from the runs'
  logged rates); final loss per stage: mean (± std over seeds);
- success per env and split: the episodes of all seeds pooled, with the 95% Wilson interval (and each seed's rate);
- latency per chunk: median of ``Policy.predict`` calls on one fixed observation (``runner.measure_preset``), of the
  first training seed's trained SFT checkpoint; the sizes table's latencies are random-init models (``sizes``).

The report opens with a verdict per env and split (``verdicts``), read off the Wilson intervals alone: a reader who
sees two rates, 60% and 40%, reads a winner into them whatever the intervals say, so the report says first which
differences this budget can tell apart. ``--quick`` (recipe ``quick``) is called a smoke test wherever its table is
shown: its 2 + 2 episodes check that every step runs, never which preset is better.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
from datetime import UTC, datetime
from pathlib import Path

from unified_vla.recipes.chain import STAGES, mean_and_std, short_env_name, stage_chain
from unified_vla.recipes.compare.common import SPLITS, write_json
from unified_vla.recipes.compare.recipe import Recipe

SCHEMA = "uvla-compare/1"
SPLIT_NAMES = {"train": "train", "heldout": "held-out"}


def reached_steps(stage_row: dict) -> int:
    """The steps a stage run trained (a time budget may stop it before its ``steps``); a completion mark written
    before time budgets existed has no ``reached_steps``: it trained all its steps."""
    return stage_row.get("reached_steps", stage_row["steps"])


def budget_statement(recipe: Recipe, specs, budget: dict, runs: list[dict]) -> str:
    if budget.get("seconds") is not None:
        return _time_budget_statement(recipe, specs, budget["seconds"], runs)
    steps = recipe.steps
    pre = steps.t2a + steps.cpt
    chains = "; ".join(
        f"{spec.name}: " + " -> ".join(f"{p.stage.upper()} {p.steps}" for p in stage_chain(spec, recipe.steps))
        for spec in specs)
    text = (f"equal training steps at equal batch: {pre + steps.sft} optimiser steps per preset and seed at batch "
            f"{recipe.batch_size} ({pre} before SFT, {steps.sft} SFT) — {chains}. Not equal wall-clock: each preset's "
            "train time on this machine is in the table")
    if budget.get("total_steps") is not None:
        text += f" (--budget-steps {budget['total_steps']}, split in the '{recipe.name}' recipe's stage proportions)"
    return text + "."


def _time_budget_statement(recipe: Recipe, specs, seconds: float, runs: list[dict]) -> str:
    chains = "; ".join(
        f"{spec.name}: " + " -> ".join(f"{p.stage.upper()} {p.seconds:.4g} s (at most {p.steps} steps)"
                                       for p in stage_chain(spec, recipe.steps, seconds))
        for spec in specs)
    reached = "; ".join(
        f"{run['preset']} seed {run['seed']}: " + ", ".join(
            f"{s['stage'].upper()} {reached_steps(s)}/{s['steps']}" for s in run["stages"]) for run in runs)
    loads = [s["load_1min"] for run in runs for s in run["stages"] if s.get("load_1min") is not None]
    load = f" 1-minute load average at the stages' starts: {min(loads):.2f}–{max(loads):.2f}." if loads else ""
    return (f"equal wall-clock on this machine: {seconds:g} s of training per preset and seed (the training loop's "
            "time; model build, data opening and evaluation not counted), split over each preset's chain in the "
            f"'{recipe.name}' recipe's step proportions — {chains}; at batch {recipe.batch_size}. A stage stops after "
            "the step at which its training time reaches its share, or at its step bound if that comes first, on the "
            "learning-rate schedule of its step bound (truncated where the time ran out). The runs were trained one "
            f"after another, never two at once.{load} Steps reached (of the bound; below it: stopped by its share): "
            f"{reached}.")


def build_results(specs, recipe: Recipe, seeds: list[int], runs: list[dict], evaluations: list[dict], measured: list[dict],
                  *, budget: dict, command: list[str] | None, num_envs: int, sizes: list[dict] | None = None) -> dict:
    """``sizes``: ``runner.measure_sizes``' rows (params and latency of each compared family at sizes tiny and
    small, random init), measured in the same run; None for results that predate it."""
    import torch

    from unified_vla.evaluation.runner import EVAL_SEED_BASE

    by_name = {m["preset"]: m for m in measured}
    table = []
    for spec in specs:
        preset_runs = [r for r in runs if r["preset"] == spec.name]
        table.append(_table_row(spec, preset_runs, [e for e in evaluations if e["preset"] == spec.name],
                                by_name[spec.name], recipe))
    return {
        "schema": SCHEMA,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": command,
        "budget": {**budget, "kind": "steps" if budget.get("seconds") is None else "seconds",
                   "batch_size": recipe.batch_size, "statement": budget_statement(recipe, specs, budget, runs),
                   "stage_steps": {spec.name: {p.stage: p.steps for p in stage_chain(spec, recipe.steps)}
                                   for spec in specs},
                   # a time budget's share of each stage (its max_seconds; the steps it reached: runs' reached_steps)
                   **({} if budget.get("seconds") is None else {"stage_seconds": {
                       spec.name: {p.stage: p.seconds for p in stage_chain(spec, recipe.steps, budget["seconds"])}
                       for spec in specs}})},
        "recipe": recipe.model_dump(mode="json"),
        "training_seeds": list(seeds),
        "evaluation": {"envs": list(recipe.envs), "splits": list(SPLITS), "episodes_per_split": recipe.eval_episodes,
                       "episode_seeds": [EVAL_SEED_BASE + i for i in range(recipe.eval_episodes)],
                       "num_envs": num_envs, "checkpoint": "each seed's final SFT checkpoint"},
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(), "python": sys.version.split()[0], "torch": torch.__version__},
        "presets": [{"name": spec.name, "family": spec.family, "size": spec.size,
                     "chain": [p.stage for p in stage_chain(spec, recipe.steps)],
                     **{k: by_name[spec.name][k] for k in ("params", "param_breakdown", "latency_ms", "chunk_shape", "observation_env")}}
                    for spec in specs],
        "runs": runs,
        "evaluations": evaluations,
        "table": table,
        **({} if sizes is None else {"sizes": sizes}),
    }


def _mean_std(values: list[float]) -> dict:
    mean, std = mean_and_std(values)
    return {"mean": mean, "std": std, "values": values}


def _table_row(spec, runs: list[dict], evaluations: list[dict], measured: dict, recipe: Recipe) -> dict:
    from unified_vla.evaluation.stats import wilson_interval

    seconds = [sum(s["train_seconds"] for s in r["stages"]) for r in runs
               if all(s["train_seconds"] is not None for s in r["stages"])]
    resumed = any(s["resumed_from_step"] for r in runs for s in r["stages"])
    stage_rows = [s for r in runs for s in r["stages"]]
    loop_seconds = sum(reached_steps(s) * s["batch_size"] / s["samples_per_s"]
                       for s in stage_rows if s["samples_per_s"])
    samples = sum(reached_steps(s) * s["batch_size"] for s in stage_rows if s["samples_per_s"])
    losses = {stage: _mean_std([s["final_loss"] for s in stage_rows if s["stage"] == stage])
              for stage in STAGES if any(s["stage"] == stage for s in stage_rows)}
    success: dict[str, dict] = {}
    for env_id in recipe.envs:
        success[env_id] = {}
        for split in SPLITS:
            rows = [e for e in evaluations if e["env"] == env_id and e["split"] == split]
            k, n = sum(e["successes"] for e in rows), sum(e["episodes"] for e in rows)
            success[env_id][split] = {"successes": k, "episodes": n, "rate": k / n if n else float("nan"),
                                      "ci95": list(wilson_interval(k, n)),
                                      "seed_rates": [e["success_rate"] for e in sorted(rows, key=lambda e: e["seed"])]}
    return {"preset": spec.name, "params": measured["params"],
            "train_seconds": statistics.fmean(seconds) if seconds else None, "train_seconds_partial": resumed,
            "samples_per_s": samples / loop_seconds if loop_seconds else None,
            "final_loss": losses, "success": success, "latency_ms": measured["latency_ms"]["median"]}


# ---------------------------------------------------------------- text
def _params(n: int) -> str:
    for unit, size in (("B", 1e9), ("M", 1e6), ("k", 1e3)):
        if n >= size:
            return f"{n / size:.2f}{unit}"
    return str(n)


def _seconds(row: dict) -> str:
    if row["train_seconds"] is None:
        return "n/a"
    s = row["train_seconds"]
    text = f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"
    return text + ("*" if row["train_seconds_partial"] else "")


def _loss(cell: dict | None) -> str:
    if cell is None:
        return "—"
    def number(v: float) -> str:
        return f"{v:.4f}" if abs(v) < 10 else f"{v:.4g}"

    if len(cell["values"]) > 1:
        return f"{number(cell['mean'])} ± {cell['std']:.2g}"
    return number(cell["mean"])


def _success(cell: dict) -> str:
    low, high = cell["ci95"]
    text = f"{cell['successes']}/{cell['episodes']} {cell['rate']:.0%} [{low:.0%}, {high:.0%}]"
    if len(cell["seed_rates"]) > 1:
        text += " (seeds " + "/".join(f"{r:.0%}" for r in cell["seed_rates"]) + ")"
    return text


NO_DIFFERENCE = "no difference at this budget"


def is_smoke_test(results: dict) -> bool:
    """``uvla compare --quick``: the smallest budget that runs every step, not a measurement."""
    return results["recipe"].get("name") == "quick"


def smoke_test_line(results: dict) -> str:
    return (f"**Smoke test** (`--quick`): the smallest budget that runs every step "
            f"({results['evaluation']['episodes_per_split']} episodes per split); its numbers check that the "
            "comparison runs end to end, not which preset is better.")


def _interval(cell: dict) -> str:
    low, high = cell["ci95"]
    return f"{cell['successes']}/{cell['episodes']} [{low:.0%}, {high:.0%}]"


def verdicts(results: dict) -> list[dict]:
    """Per env and split, what the 95% Wilson intervals of the pooled success say: "A above B" for every pair whose
    intervals separate (A's lower bound above B's upper one), else "no difference at this budget". Nothing else
    enters (not the rates' order, not a test of its own): the verdict is the table's intervals, stated."""
    rows = results["table"]
    out = []
    for env_id in results["evaluation"]["envs"]:
        for split in SPLITS:
            cells = [(row["preset"], row["success"][env_id][split]) for row in rows]
            separated = []
            for i, (a, cell_a) in enumerate(cells):
                for b, cell_b in cells[i + 1:]:
                    if cell_a["episodes"] and cell_b["episodes"]:
                        if cell_a["ci95"][0] > cell_b["ci95"][1]:
                            separated.append(f"{a} above {b}")
                        elif cell_b["ci95"][0] > cell_a["ci95"][1]:
                            separated.append(f"{b} above {a}")
            pairs = len(cells) * (len(cells) - 1) // 2
            verdict = "; ".join(separated) if separated else NO_DIFFERENCE
            out.append({"env": env_id, "split": split, "verdict": verdict, "separated": separated,
                        "all_pairs_separate": len(separated) == pairs,
                        "intervals": {name: _interval(cell) for name, cell in cells}})
    return out


def verdict_lines(results: dict) -> list[str]:
    """The report's opening: one line per env and split, saying which way the intervals point and that they do."""
    lines = []
    for v in verdicts(results):
        intervals = ", ".join(f"{name} {text}" for name, text in v["intervals"].items())
        if not v["separated"]:
            why = f"the intervals overlap: {intervals}"
        elif v["all_pairs_separate"]:
            why = f"the intervals separate: {intervals}"
        else:
            why = f"those intervals separate, the other pairs overlap: {intervals}"
        lines.append(f"- {short_env_name(v['env'])} {SPLIT_NAMES[v['split']]}: **{v['verdict']}** ({why})")
    return lines


LATENCY_COLUMN = "latency / chunk (trained)"  # the trained checkpoint's; the sizes table's are random-init models


def table_columns(results: dict) -> list[str]:
    envs = results["evaluation"]["envs"]
    stages = [s for s in STAGES if any(s in row["final_loss"] for row in results["table"])]
    return (["preset", "params", "train time", "samples/s", *[f"loss {s.upper()}" for s in stages],
             *[f"{short_env_name(e)} {SPLIT_NAMES[split]}" for e in envs for split in SPLITS], LATENCY_COLUMN])


def table_rows(results: dict) -> list[list[str]]:
    envs = results["evaluation"]["envs"]
    stages = [s for s in STAGES if any(s in row["final_loss"] for row in results["table"])]
    out = []
    for row in results["table"]:
        out.append([row["preset"], _params(row["params"]), _seconds(row),
                    "n/a" if row["samples_per_s"] is None else f"{row['samples_per_s']:.1f}",
                    *[_loss(row["final_loss"].get(s)) for s in stages],
                    *[_success(row["success"][e][split]) for e in envs for split in SPLITS],
                    f"{row['latency_ms']:.1f} ms"])
    return out


def _pooled_lines(results: dict) -> list[str]:
    """A pooled report (``uvla compare --pool``) names its folders (or files), their seeds and machines."""
    if not results.get("pooled_from"):
        return []
    def source(path: Path) -> Path:  # the folder, or the file where it was pooled from a kept results file
        return path.parent if path.name == "results.json" else path

    parts = [f"`{source(Path(p['results']))}` (seeds {', '.join(map(str, p['training_seeds']))}; "
             f"{p['machine']['processor']}, {p['machine']['cpus']} CPUs; {p['created_utc']})"
             for p in results["pooled_from"]]
    return [f"- **Pooled** from {'; '.join(parts)}. Params, latency and the sizes table: the first folder's."]


def _size_lines(results: dict) -> list[str]:
    """The sizes table: each compared family at tiny and small, measured one after another in this run."""
    sizes = results.get("sizes")
    if not sizes:
        return []
    first = sizes[0]
    lines = ["## Sizes: params and latency per chunk, tiny and small (random init)", "",
             f"Measured in this run, one after another, like the first table's latency ({first['latency_ms']['repeats']} "
             f"timed `predict` calls after {first['latency_ms']['warmup']} warm-up, the same observation of "
             f"{first['observation_env']}, {first['latency_ms']['threads']} torch thread(s)), but of other models: "
             "these are random-init models, not the trained checkpoints of the first table (a parameter count and a "
             "forward pass's time do not depend on the weights), behind the normalisation stats of the family's "
             "compared preset; only the presets in the first table were trained. So a tiny row here and that preset's "
             f"`{LATENCY_COLUMN}` time the same computation, a few minutes apart, and differ by the machine's drift.",
             "", "| preset | params | latency / chunk, median (random init) | p10–p90 | chunk |", "|---|---|---|---|---|"]
    for row in sizes:
        latency = row["latency_ms"]
        lines.append(f"| {row['preset']} | {_params(row['params'])} | {latency['median']:.1f} ms | "
                     f"{latency['p10']:.1f}–{latency['p90']:.1f} ms | {' x '.join(map(str, row['chunk_shape']))} |")
    return [*lines, ""]


def markdown(results: dict) -> str:
    from unified_vla.evaluation.runner import EVAL_SEED_BASE

    names = [p["name"] for p in results["presets"]]
    ev = results["evaluation"]
    seeds = results["training_seeds"]
    columns = table_columns(results)
    lines = [f"# uvla compare: {' vs '.join(names)}", ""]
    if is_smoke_test(results):
        lines += [f"> {smoke_test_line(results)}", ""]
    lines += ["## Verdict, from the 95% Wilson intervals", "", *verdict_lines(results), "",
              "Stated from the intervals of the table below alone: two presets differ where their intervals separate; "
              "where they overlap, this budget (episodes, seeds) cannot tell them apart, which is not a finding that "
              "they are equal.", "", "## Results", ""]
    if results.get("command"):
        lines += ["```bash", " ".join(results["command"]), "```", ""]
    lines += [
        f"- **Budget**: {results['budget']['statement']}",
        f"- **Data**: recipe `{results['recipe']['name']}` ({results['recipe']['data']}); collected once under "
        "`data/` and shared by every preset and seed.",
        f"- **Training seeds**: {', '.join(map(str, seeds))} (`--set seed=K`; nothing else differs between seeds).",
        f"- **Evaluation**: each seed's final SFT checkpoint, {ev['episodes_per_split']} episodes per split "
        f"(train, held-out) in {', '.join(ev['envs'])}; episode seeds {EVAL_SEED_BASE}..{EVAL_SEED_BASE + ev['episodes_per_split'] - 1} "
        f"for every preset and seed (recorded per evaluation in results.json), `--num-envs {ev['num_envs']}`.",
        f"- **Machine**: {results['machine']['processor']}, {results['machine']['cpus']} CPUs, "
        f"torch {results['machine']['torch']}, {results['machine']['platform']}"
        + (f"; {results['budget']['jobs']} runs trained at once (`--jobs`), one process each."
           if results["budget"].get("jobs", 1) > 1 else "."),
        *_pooled_lines(results),
        "",
        "| " + " | ".join(columns) + " |",
        "|" + "---|" * len(columns),
    ]
    lines += ["| " + " | ".join(cells) + " |" for cells in table_rows(results)]
    latency = results["presets"][0]["latency_ms"]
    lines += [
        "",
        "How to read it:",
        "- **success**: successes / episodes pooled over the training seeds, rate and its 95% Wilson interval"
        + (" (then each seed's rate)" if len(seeds) > 1 else "") + "; two presets differ only where the intervals "
        "leave each other.",
        "- **loss**: each preset's own training objective at the last step of the stage (the preset's `loss` "
        "settings), so losses compare seeds and stages of one preset, not two presets. π0 has no T2A: its CPT "
        "takes the T2A steps too (the Budget line).",
        "- **train time**: wall-clock of the preset's stage runs (model build and data opening included), summed "
        "over its chain, mean over seeds" + "; * = a run resumed after an interruption: only its part after the "
        "resume is counted" + ("; with a time budget, the budget's seconds plus what it does not count"
                               if results["budget"]["kind"] == "seconds" else "") + ".",
        "- **samples/s**: training samples over the training loop's time (the runs' logged rates).",
        f"- **{LATENCY_COLUMN}**: median of {latency['repeats']} `Policy.from_checkpoint(...).predict(obs)` calls on "
        f"each preset's first training seed's SFT checkpoint, after {latency['warmup']} warm-up, on one fixed "
        f"observation of {results['presets'][0]['observation_env']}, {latency['threads']} torch thread(s), this "
        "machine (p10–p90 in the plot)" + ("; the sizes table below times random-init models of each family at "
                                          "tiny and small the same way" if results.get("sizes") else "") + ".",
        "- **params**: counted on the loaded model, tied tensors once; the breakdown per component is in results.json.",
        "",
        *_size_lines(results),
        "![loss vs step per stage](losses.png)",
        "",
        "![success per env with 95% intervals](success.png)",
        "",
        "![latency per chunk](latency.png)",
        "",
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------- plots
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_losses(results: dict, path: Path) -> None:
    plt = _pyplot()
    stages = [s for s in STAGES if any(st["stage"] == s for r in results["runs"] for st in r["stages"])]
    fig, axes = plt.subplots(1, len(stages), figsize=(4.5 * len(stages), 3.6), squeeze=False)
    colours = {p["name"]: f"C{i}" for i, p in enumerate(results["presets"])}
    for ax, stage in zip(axes[0], stages, strict=True):
        spread: list[float] = []
        for run in results["runs"]:
            for st in run["stages"]:
                if st["stage"] == stage and st["curve"]:
                    steps, losses = zip(*st["curve"], strict=True)
                    ax.plot(steps, losses, color=colours[run["preset"]], alpha=0.85, marker="." if len(steps) < 30 else None,
                            linestyle=("-", "--", ":", "-.")[run["seed"] % 4], label=f"{run['preset']} seed {run['seed']}")
                    spread.extend(losses)
        ax.set_title(stage.upper())
        ax.set_xlabel("optimiser step")
        if spread and min(spread) > 0 and max(spread) / min(spread) > 20:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("training loss (each preset's own)")
    handles, labels = axes[0][-1].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)), fontsize=8)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_success(results: dict, path: Path) -> None:
    plt = _pyplot()
    envs = results["evaluation"]["envs"]
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.6), squeeze=False)
    rows = results["table"]
    width = 0.8 / len(rows)
    for ax, env_id in zip(axes[0], envs, strict=True):
        for i, row in enumerate(rows):
            cells = [row["success"][env_id][split] for split in SPLITS]
            rates = [c["rate"] for c in cells]
            errors = [[c["rate"] - c["ci95"][0] for c in cells], [c["ci95"][1] - c["rate"] for c in cells]]
            xs = [j + (i - (len(rows) - 1) / 2) * width for j in range(len(SPLITS))]
            ax.bar(xs, rates, width, yerr=errors, capsize=4, label=row["preset"], color=f"C{i}")
        ax.set_xticks(range(len(SPLITS)), [SPLIT_NAMES[s] for s in SPLITS])
        ax.set_ylim(0, 1)
        ax.set_ylabel("success rate (95% Wilson)")
        ax.set_title(short_env_name(env_id))
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_latency(results: dict, path: Path) -> None:
    plt = _pyplot()
    presets = results["presets"]
    fig, ax = plt.subplots(figsize=(1.8 * len(presets) + 2, 3.6))
    medians = [p["latency_ms"]["median"] for p in presets]
    errors = [[p["latency_ms"]["median"] - p["latency_ms"]["p10"] for p in presets],
              [p["latency_ms"]["p90"] - p["latency_ms"]["median"] for p in presets]]
    ax.bar(range(len(presets)), medians, yerr=errors, capsize=4, color=[f"C{i}" for i in range(len(presets))])
    ax.set_xticks(range(len(presets)), [f"{p['name']}\n{_params(p['params'])} params" for p in presets], fontsize=8)
    ax.set_ylabel("ms per chunk, trained checkpoint (median, p10–p90)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(results: dict, out: Path) -> None:
    write_json(out / "results.json", results)
    (out / "report.md").write_text(markdown(results))
    plot_losses(results, out / "losses.png")
    plot_success(results, out / "success.png")
    plot_latency(results, out / "latency.png")
