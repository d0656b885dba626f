"""Mutation harness: plant known bugs one at a time and check that the fast tests catch each.

    .venv/bin/python tests/mutation/run_mutants.py            # all 35 mutants (7 min 14 s on 2 busy cores)
    .venv/bin/python tests/mutation/run_mutants.py --only euler-grid-reversed,dit-cached-padding-mask
    .venv/bin/python tests/mutation/run_mutants.py --list     # the table of mutants, nothing run
    make mutants                                              # the same, all of them

Each mutant is one exact text replacement in one file of the package (``old`` must occur exactly
once, so a refactor that moves the code makes the harness say "stale", never silently pass). The
working tree (tracked and untracked-not-ignored files, i.e. uncommitted edits included) is copied
once to a temporary folder; each mutant is applied there, the tests most likely to catch it run
against the copy (``PYTHONPATH`` points at it, no bytecode is written, so no stale ``.pyc``
survives a restore), and the file is restored before the next one. A mutant is *caught* when a
test fails (or errors, or times out), *survived* when they all pass. Before any mutant, the
union of the targeted tests runs once on the unmutated copy: a target that fails there would make
every "caught" meaningless, so the harness stops.

The per-mutant test lists keep the run affordable; they are the fast tests written to catch that
kind of bug (issue 22). The default suite never collects this folder: its name does not match
``test_*.py`` and ``tests/conftest.py`` lists it in ``collect_ignore``.

Output: a markdown table on stdout and, with ``--json PATH``, the same rows as JSON. The exit
status is 0 only when every mutant was caught and the baseline passed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Mutant:
    id: str
    area: str  # model | data | training | evaluation | envs
    file: str  # relative to the repository root
    old: str  # exact text, present exactly once
    new: str
    tests: tuple[str, ...]  # pytest targets (files or node ids) expected to catch it
    bug: str  # what the mutant breaks, in words


STAGES_LOOP = "tests/test_stages.py::test_grad_accum_and_bf16_in_the_real_loop"
STAGES_EMA = "tests/test_stages.py::test_ema_in_the_loop_follows_its_formula_and_is_what_eval_loads"

MUTANTS: tuple[Mutant, ...] = (
    # ---- model: flow maths, the policy's inputs, the DiT's masks, the loss -------------------------
    Mutant("euler-grid-reversed", "model", "unified_vla/models/sampling.py",
           "tau = torch.full((x.shape[0],), 1.0 + i * dt, device=x.device)",
           "tau = torch.full((x.shape[0],), i / num_steps, device=x.device)",
           ("tests/test_flow_closed_form.py",), "Euler tau grid runs 0 -> 1 instead of 1 -> 0 (planted bug 1)"),
    Mutant("euler-step-sign", "model", "unified_vla/models/sampling.py",
           "x = x + dt * velocity(x, tau).float()", "x = x - dt * velocity(x, tau).float()",
           ("tests/test_flow_closed_form.py",), "Euler steps move up the velocity instead of down"),
    Mutant("flow-target-sign", "model", "unified_vla/models/sampling.py",
           "return (1 - t) * actions + t * noise, noise - actions",
           "return (1 - t) * actions + t * noise, actions - noise",
           ("tests/test_flow_closed_form.py",), "target velocity a - eps instead of eps - a"),
    Mutant("uniform-tau-skewed", "model", "unified_vla/models/sampling.py",
           "unit = torch.rand(batch_size, generator=generator)",
           "unit = torch.rand(batch_size, generator=generator).sqrt()",
           ("tests/test_flow_closed_form.py",), "the 'uniform' training time leans towards tau = 1"),
    Mutant("policy-state-unnormalised", "model", "unified_vla/policy.py",
           "native = make_normalizer(self.model.preset.action.normalization, self.state_stats[key]).normalize(native)",
           "native = native",
           ("tests/test_policy_parity.py",), "Policy.sample feeds the native state (planted bug 2)"),
    Mutant("policy-default-fps", "model", "unified_vla/policy.py",
           "fps=self.fps.get(key),", "fps=None,",
           ("tests/test_policy_parity.py",), "inference prompt states the YAML's rate, training the dataset's"),
    Mutant("policy-views-dict-order", "model", "unified_vla/policy.py",
           "views = [(view, np.asarray(images[view])) for view in body.cameras if view in images]",
           "views = [(view, np.asarray(images[view])) for view in images]",
           ("tests/test_policy_parity.py",), "views fed in the observation dict's (sorted) order"),
    Mutant("dit-cached-padding-mask", "model", "unified_vla/models/dit_expert.py",
           "keys = torch.cat([context.mask, context.mask.new_ones(b, self.horizon)], dim=1)",
           "keys = torch.cat([torch.ones_like(context.mask), context.mask.new_ones(b, self.horizon)], dim=1)",
           ("tests/test_models_dit.py",), "cached DiT path attends to context padding (planted bug 3)"),
    Mutant("dit-joint-padding-mask", "model", "unified_vla/models/dit_expert.py",
           "keys = torch.cat([ctx_mask, ctx_mask.new_ones(b, h)], dim=1)",
           "keys = torch.cat([torch.ones_like(ctx_mask), ctx_mask.new_ones(b, h)], dim=1)",
           ("tests/test_models_dit.py",), "joint (uncached) DiT path attends to context padding"),
    Mutant("loss-level-one-over-all-steps", "model", "unified_vla/losses.py",
           "per_channel = squared.sum(dim=1) / steps_per_channel.clamp(min=1)",
           "per_channel = squared.sum(dim=1) / mask.shape[1]",
           ("tests/test_losses.py",), "masked loss averages over all H steps, padding included"),
    Mutant("prompt-views-before-qwen-prompt", "model", "unified_vla/models/processing.py",
           "return prompt + views if self.is_qwen else views + prompt", "return views + prompt",
           ("tests/test_embodiment.py",), "Qwen stream puts the views before the prompt"),
    # ---- data: normalisation, prompts, views, padding, stats, mixture weights, labels ---------------
    Mutant("quantile-unnormalise-scale", "data", "unified_vla/action_space.py",
           "return values * self._half_range + self._centre", "return values * self._half_range * 2 + self._centre",
           ("tests/test_action_space.py", "tests/test_data_stats.py"), "quantile inverse is not the inverse"),
    Mutant("dataset-prompt-default-fps", "data", "unified_vla/data/dataset.py",
           "render_prompt(self.instruction(task, draw), fps=self.fps,",
           "render_prompt(self.instruction(task, draw), fps=None,",
           ("tests/test_policy_parity.py",), "training prompt states the YAML's rate, not the dataset's"),
    Mutant("dataset-state-native", "data", "unified_vla/data/dataset.py",
           "pack_state(self.state_normalizer.normalize(state_native)[0].astype(np.float32), self.action_dim)",
           "pack_state(state_native[0].astype(np.float32), self.action_dim)",
           ("tests/test_policy_parity.py",), "the data pipeline feeds the native state"),
    Mutant("dataset-views-sorted", "data", "unified_vla/data/dataset.py",
           "for view in self.views]", "for view in sorted(self.views)]",
           ("tests/test_policy_parity.py",), "training views in sorted order, not the prompt's camera order"),
    Mutant("dataset-padding-counted-valid", "data", "unified_vla/data/dataset.py",
           "valid = int((~is_pad).sum())", "valid = len(is_pad)",
           ("tests/test_data_dataset.py",), "steps past the episode end are labels (LeRobot's repeats)"),
    Mutant("mixture-stats-merged", "data", "unified_vla/data/loader.py",
           "return {s.name: s.stats.to_dict() for s in self.sources if s.stats is not None}",
           "return {s.name: self.sources[0].stats.to_dict() for s in self.sources if s.stats is not None}",
           ("tests/test_data_stats.py",), "the checkpoint's stats dict holds one dataset's stats for all"),
    Mutant("mixture-alpha-ignored", "data", "unified_vla/data/mixture.py",
           'return float(frames) ** (alpha if exponent == "alpha" else float(exponent))',
           'return float(frames) ** (0.5 if exponent == "alpha" else float(exponent))',
           ("tests/test_data_mixture.py",), "n^alpha weights ignore the file's alpha"),
    Mutant("collect-label-is-noisy-action", "data", "unified_vla/data/collect.py",
           '"action": expert, "plan"', '"action": executed, "plan"',
           ("tests/test_collect.py::test_chunk_labels_are_the_experts_plan_not_the_noisy_path",),
           "DART noise leaks into the recorded action"),
    # ---- training loop ----------------------------------------------------------------------------
    Mutant("grad-accum-ignored", "training", "unified_vla/training/run.py",
           "for _ in range(config.grad_accum):", "for _ in range(1):",
           (STAGES_LOOP,), "the loop takes one micro-batch whatever grad_accum says"),
    Mutant("bf16-ignored", "training", "unified_vla/training/run.py",
           'autocast = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if config.bf16 else nullcontext',
           "autocast = nullcontext",
           (STAGES_LOOP,), "bf16 = true trains in fp32"),
    Mutant("ema-not-updated-in-loop", "training", "unified_vla/training/run.py",
           "            ema.update(model)\n", "            pass\n",
           (STAGES_EMA,), "the loop never updates the EMA (checkpoints hold the initial weights)"),
    Mutant("ema-decay-swapped", "training", "unified_vla/training/ema.py",
           "lerp_(param.detach().float(), 1.0 - self.decay)", "lerp_(param.detach().float(), self.decay)",
           ("tests/test_training_machinery.py::test_ema_follows_the_formula",), "EMA weights decay and 1 - decay swapped"),
    Mutant("resume-config-unchecked", "training", "unified_vla/training/run.py",
           "        if changed:\n", "        if changed and False:\n",
           ("tests/test_training_machinery.py::test_resume_refuses_a_changed_config_and_names_the_fields",),
           "--resume continues with a changed config"),
    Mutant("warmup-starts-at-zero", "training", "unified_vla/training/optim.py",
           "return (step + 1) / warmup_steps", "return step / warmup_steps",
           ("tests/test_training_machinery.py::test_warmup_cosine_schedule",), "the first step has lr 0"),
    # ---- evaluation -------------------------------------------------------------------------------
    Mutant("wilson-centre-is-p", "evaluation", "unified_vla/evaluation/stats.py",
           "centre = (p + z * z / (2 * trials)) / denom", "centre = p",
           ("tests/test_evaluation_stats.py",), "Wilson interval centred on the raw proportion"),
    Mutant("eval-seeds-from-zero", "evaluation", "unified_vla/evaluation/runner.py",
           "EVAL_SEED_BASE = 1_000_000", "EVAL_SEED_BASE = 0",
           ("tests/test_evaluation_seeds.py",), "evaluation scores the collection's layouts"),
    Mutant("eval-episode-seed-ignored", "evaluation", "unified_vla/evaluation/runner.py",
           "seeds.append(seed + next_episode)", "seeds.append(next_episode)",
           ("tests/test_evaluation_seeds.py",), "episodes reset from 0, 1, ... whatever the seed base"),
    Mutant("eval-ignores-ema", "evaluation", "unified_vla/policy.py",
           'if use_ema and (folder / "ema.safetensors").exists():', "if False:",
           (STAGES_EMA,), "load_policy evaluates the last weights, not the EMA"),
    # ---- envs: success predicates -------------------------------------------------------------------
    Mutant("tabletop-release-ignored", "envs", "unified_vla/envs/tabletop.py",
           "released = self.aperture() > 0.9", "released = True",
           ("tests/test_envs_success_predicates.py",), "success with the gripper still closed on the cube"),
    Mutant("tabletop-height-ignored", "envs", "unified_vla/envs/tabletop.py",
           "resting = cube[2] < CUBE_HALF + 0.006", "resting = True",
           ("tests/test_envs_success_predicates.py",), "success with the cube held above the pad"),
    Mutant("tabletop-any-cube", "envs", "unified_vla/envs/tabletop.py",
           "on_pad = bool(np.all(np.abs(cube[:2] - pad[:2]) < PAD_HALF - 0.01))",
           "on_pad = any(bool(np.all(np.abs(self.cube_position(c)[:2] - pad[:2]) < PAD_HALF - 0.01)) "
           "for c in ('cube_a', 'cube_b'))",
           ("tests/test_envs_success_predicates.py",), "success with the wrong cube on the pad"),
    Mutant("nav-any-landmark", "envs", "unified_vla/envs/mobile_nav.py",
           "success = self.distance_to_goal() < SUCCESS_RADIUS",
           "success = min(float(np.linalg.norm(self.pose()[:2] - m['xy'])) for m in self.landmarks) < SUCCESS_RADIUS",
           ("tests/test_envs_success_predicates.py",), "success at whichever landmark is reached"),
    Mutant("liftbar-one-hand", "envs", "unified_vla/envs/bimanual.py",
           "return bool(lifted and all(self.holds(arm, points[arm]) for arm in ARMS))",
           "return bool(lifted and any(self.holds(arm, points[arm]) for arm in ARMS))",
           ("tests/test_envs_success_predicates.py",), "the bar counts as lifted with one hand open"),
    Mutant("nav-prompt-drops-base", "data", "unified_vla/embodiment.py",
           'return "navigating on the ground" + (" with a mobile base" if self.mobile_base else "")',
           'return "navigating on the ground"',
           ("tests/test_embodiment.py",), "the navigation prompt no longer names the mobile base"),
    # RL (stage IV)
    Mutant("gae-bootstraps-across-episode-end", "rl", "unified_vla/rl/ppo.py",
           "delta = rewards[t] + gamma * next_value * not_done[t] - values[t]",
           "delta = rewards[t] + gamma * next_value - values[t]",
           ("tests/test_rl_ppo.py",), "GAE bootstraps from the next episode's value after a done"),
    Mutant("value-head-no-stop-gradient", "rl", "unified_vla/rl/value.py",
           "return self.net(pooled.detach().float()).squeeze(-1)",
           "return self.net(pooled.float()).squeeze(-1)",
           ("tests/test_rl_stage.py::test_the_value_loss_moves_neither_the_vlm_nor_the_actor",),
           "the critic's loss reaches the VLM (no stop-gradient)"),
    Mutant("sde-no-t1-guard", "rl", "unified_vla/rl/flow_sde.py",
           "one_minus_t = (1 - t).clamp(min=dt)",
           "one_minus_t = 1 - t",
           ("tests/test_rl_flow_sde.py",), "sigma_t is infinite at t = 1 (no guard)"),
    Mutant("sde-mean-drops-correction", "rl", "unified_vla/rl/flow_sde.py",
           "mean = x_t - dt * (v + sigma**2 / (2 * t) * (x_t + (1 - t) * v))",
           "mean = x_t - dt * v",
           ("tests/test_rl_flow_sde.py",), "the SDE mean is the Euler step (marginals no longer match)"),
    Mutant("ppo-advantage-sign", "rl", "unified_vla/rl/ppo.py",
           "unclipped = -advantages * ratio",
           "unclipped = advantages * ratio",
           ("tests/test_rl_ppo.py",), "the surrogate ascends the wrong way"),
    Mutant("logprob-ignores-mask", "rl", "unified_vla/rl/flow_sde.py",
           "return (per_entry * mask.float()).flatten(1).sum(1)",
           "return per_entry.flatten(1).sum(1)",
           ("tests/test_rl_flow_sde.py",), "the log-prob counts entries the env never executed"),
)


def tree_files(root: Path) -> list[str]:
    """Tracked and untracked-not-ignored files that exist (the working tree as the suite sees it)."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                         cwd=root, check=True, capture_output=True).stdout.decode()
    return [p for p in out.split("\0") if p and ((root / p).is_file() or (root / p).is_symlink())]


def copy_tree(root: Path, dest: Path) -> None:
    for rel in tree_files(root):
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if (root / rel).is_symlink():  # unified_vla/_shipped/* link to the top-level folders: keep them links
            os.symlink(os.readlink(root / rel), target)
        else:
            shutil.copy2(root / rel, target)


def pytest_env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def run_pytest(tree: Path, targets: list[str], timeout: float) -> dict:
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "--no-header", *targets]
    start = time.perf_counter()
    try:
        done = subprocess.run(cmd, cwd=tree, env=pytest_env(tree), capture_output=True, text=True, timeout=timeout)
        rc, text = done.returncode, done.stdout + done.stderr
    except subprocess.TimeoutExpired as err:
        rc, text = None, (err.stdout or b"").decode(errors="replace") if isinstance(err.stdout, bytes) else (err.stdout or "")
    lines = [line for line in text.splitlines() if line.startswith(("FAILED", "ERROR"))]
    return {"rc": rc, "seconds": round(time.perf_counter() - start, 1), "failed": lines[:3],
            "tail": "\n".join(text.splitlines()[-15:])}


def check_mutants(tree: Path, mutants: list[Mutant]) -> list[str]:
    problems = []
    for m in mutants:
        path = tree / m.file
        count = path.read_text().count(m.old) if path.is_file() else -1
        if count != 1:
            problems.append(f"{m.id}: {m.file} holds its old text {count} times (stale mutant: update it)")
        for target in m.tests:
            if not (tree / target.split("::")[0]).is_file():
                problems.append(f"{m.id}: no test file {target}")
    ids = [m.id for m in mutants]
    problems += [f"duplicate id {i}" for i in sorted({i for i in ids if ids.count(i) > 1})]
    return problems


def table(rows: list[dict]) -> str:
    out = ["| # | mutant | area | file | bug | caught | by | s |", "|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        by = "; ".join(f.removeprefix("FAILED ").removeprefix("ERROR ").split(" - ")[0] for f in r["failed"][:1]) or "-"
        out.append(f"| {i} | `{r['id']}` | {r['area']} | `{r['file']}` | {r['bug']} | "
                   f"{'**caught**' if r['caught'] else 'SURVIVED'} | {by} | {r['seconds']} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="comma-separated mutant ids")
    parser.add_argument("--list", action="store_true", help="print the mutants and exit")
    parser.add_argument("--json", type=Path, help="write the rows as JSON here")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run (a timeout counts as caught)")
    parser.add_argument("--no-baseline", action="store_true", help="skip the unmutated run of the targeted tests")
    parser.add_argument("--keep", action="store_true", help="keep the temporary copy of the tree")
    args = parser.parse_args(argv)

    mutants = list(MUTANTS)
    if args.only:
        wanted = args.only.split(",")
        unknown = [w for w in wanted if w not in {m.id for m in MUTANTS}]
        if unknown:
            parser.error(f"unknown mutant ids: {', '.join(unknown)}")
        mutants = [m for m in MUTANTS if m.id in wanted]
    if args.list:
        for m in mutants:
            print(f"{m.id:34s} {m.area:10s} {m.file:36s} {' '.join(m.tests)}")
        return 0

    tree = Path(tempfile.mkdtemp(prefix="uvla-mutants-"))
    try:
        copy_tree(ROOT, tree)
        problems = check_mutants(tree, mutants)
        if problems:
            print("\n".join(problems), file=sys.stderr)
            return 2
        where = subprocess.run([sys.executable, "-c", "import unified_vla; print(unified_vla.__file__)"],
                               cwd=tree, env=pytest_env(tree), capture_output=True, text=True, check=True).stdout.strip()
        if not Path(where).resolve().is_relative_to(tree.resolve()):
            print(f"the copy imports unified_vla from {where}, not from {tree}", file=sys.stderr)
            return 2
        if not args.no_baseline:
            targets = list(dict.fromkeys(t for m in mutants for t in m.tests))
            print(f"baseline: {len(targets)} targets on the unmutated copy ...", flush=True)
            base = run_pytest(tree, targets, args.timeout * 2)
            print(f"baseline rc={base['rc']} in {base['seconds']} s", flush=True)
            if base["rc"] != 0:
                print(base["tail"], file=sys.stderr)
                print("the targeted tests fail without any mutant: fix them first", file=sys.stderr)
                return 2
        rows = []
        for number, m in enumerate(mutants, 1):
            path = tree / m.file
            original = path.read_text()
            path.write_text(original.replace(m.old, m.new, 1))
            try:
                result = run_pytest(tree, list(m.tests), args.timeout)
            finally:
                path.write_text(original)
            caught = result["rc"] != 0  # a failure, a collection error or a timeout (rc None)
            row = {**asdict(m), "tests": list(m.tests), "caught": caught, **result}
            rows.append(row)
            print(f"[{number}/{len(mutants)}] {m.id}: {'caught' if caught else 'SURVIVED'} "
                  f"(rc {result['rc']}, {result['seconds']} s)", flush=True)
        print()
        print(table(rows))
        survived = [r["id"] for r in rows if not r["caught"]]
        print(f"\n{len(rows) - len(survived)}/{len(rows)} caught" + (f"; survived: {', '.join(survived)}" if survived else ""))
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps([{k: v for k, v in r.items() if k != "tail"} for r in rows], indent=2))
        return 1 if survived else 0
    finally:
        if args.keep:
            print(f"kept the copy at {tree}", file=sys.stderr)
        else:
            shutil.rmtree(tree, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
