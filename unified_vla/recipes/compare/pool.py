"""Pool comparisons whose training seeds ran apart (``--first-seed``) into one report, as if run in one folder.

Three seeds of the results recipe take longer than a session or one machine's night, so they are run as
``uvla compare ... --seeds 1`` here and ``--first-seed 1 --seeds 2`` there; ``uvla compare --pool A --pool B --out C``
then writes C's results.json, report.md and plots from A's and B's results.json. Pooling is only allowed where it
means something: the same presets, recipe, budget and evaluation (envs, splits, episode seeds, ``--num-envs``), the
same parameter counts, and no training seed twice. Latency (and the tiny / small sizes table) is taken from the folder holding the lowest seed (each
folder measured it on its own seed's checkpoint and machine; ``pooled_from`` in results.json keeps every folder's
machine and seeds).
"""

from __future__ import annotations

import json
from pathlib import Path

from unified_vla.errors import ConfigError

MEASURED_KEYS = ("params", "param_breakdown", "latency_ms", "chunk_shape", "observation_env")


def read_results(source: Path) -> tuple[Path, dict]:
    """A comparison folder (or its results.json) -> (the file, its results)."""
    path = source / "results.json" if source.is_dir() else source
    if not path.is_file():
        raise ConfigError("--pool", str(source), "holds no results.json: run that folder's uvla compare to its end "
                          "first (it writes results.json after the last evaluation)")
    try:
        results = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ConfigError("--pool", str(path), f"is not valid JSON ({err.msg} at line {err.lineno})") from None
    from unified_vla.recipes.compare.report import SCHEMA

    if results.get("schema") != SCHEMA:
        raise ConfigError("--pool", str(path), f"is not a uvla compare results file (schema {results.get('schema')!r}, "
                          f"expected {SCHEMA!r})")
    return path, results


def _must_agree(what: str, field: str, values: dict[Path, object]) -> None:
    first_path, first = next(iter(values.items()))
    for path, value in values.items():
        if value != first:
            raise ConfigError("--pool", str(path), f"its {what} ({field}) differs from {first_path}'s: pool only "
                              "comparisons run with the same presets, recipe, budget and evaluation")


def pool_results(sources: list[Path], out: Path, command: list[str] | None = None,
                 presets: list[str] | None = None) -> dict:
    """Pooled results of several comparison folders, written under ``out`` (results.json, report.md, plots);
    ``presets``, when named, must be the folders' own."""
    from unified_vla.recipes.compare.recipe import Recipe
    from unified_vla.recipes.compare.report import build_results, write_report
    from unified_vla.recipes.compare.runner import check_presets

    if len(sources) < 2:
        raise ConfigError("--pool", " ".join(map(str, sources)) or None, "name two or more comparison folders to pool "
                          "(--pool A --pool B)")
    loaded = dict(read_results(source) for source in sources)
    if len(loaded) < len(sources):
        raise ConfigError("--pool", " ".join(map(str, sources)), "names one folder twice")
    names = {p: [x["name"] for x in r["presets"]] for p, r in loaded.items()}
    _must_agree("presets", "presets", names)
    _must_agree("recipe", "recipe", {p: r["recipe"] for p, r in loaded.items()})
    _must_agree("budget", "budget.kind, stage_steps, seconds",
                {p: (r["budget"]["kind"], r["budget"]["stage_steps"], r["budget"].get("seconds"))
                 for p, r in loaded.items()})
    _must_agree("evaluation", "evaluation", {p: r["evaluation"] for p, r in loaded.items()})
    _must_agree("parameter counts", "presets[].params",
                {p: [x["params"] for x in r["presets"]] for p, r in loaded.items()})
    held = next(iter(names.values()))
    if presets is not None and list(presets) != held:
        raise ConfigError("PRESET", " ".join(presets), f"the pooled folders compare {' '.join(held)}; name none "
                          "(--pool takes the folders' presets) or those, in that order")
    seen: dict[int, Path] = {}
    for path, results in loaded.items():
        for seed in results["training_seeds"]:
            if seed in seen:
                raise ConfigError("--pool", str(path), f"holds training seed {seed}, which {seen[seed]} holds too: "
                                  "each seed may be pooled once (run the others with --first-seed)")
            seen[seed] = path
    by_first_seed = sorted(loaded.items(), key=lambda item: min(item[1]["training_seeds"]))
    first = by_first_seed[0][1]
    specs = check_presets(held)
    order = {spec.name: i for i, spec in enumerate(specs)}
    runs = sorted((run for _, r in by_first_seed for run in r["runs"]), key=lambda run: (order[run["preset"]], run["seed"]))
    evaluations = sorted((e for _, r in by_first_seed for e in r["evaluations"]),
                         key=lambda e: (order[e["preset"]], e["seed"], e["env"], e["split"]))
    measured = [{"preset": p["name"], **{k: p[k] for k in MEASURED_KEYS}} for p in first["presets"]]
    budget = {"total_steps": first["budget"].get("total_steps"), "seconds": first["budget"].get("seconds")}
    pooled = build_results(specs, Recipe.model_validate(first["recipe"]), sorted(seen), runs, evaluations, measured,
                           budget=budget, command=command, num_envs=first["evaluation"]["num_envs"],
                           sizes=first.get("sizes"))
    pooled["machine"] = first["machine"]
    pooled["pooled_from"] = [{"results": str(path), "training_seeds": r["training_seeds"], "command": r["command"],
                              "machine": r["machine"], "created_utc": r["created_utc"]} for path, r in by_first_seed]
    out.mkdir(parents=True, exist_ok=True)
    write_report(pooled, out)
    return pooled
