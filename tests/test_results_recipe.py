"""``uvla demo --results``: per evaluated env, demos with its noise -> per training seed a start-frame stage -> SFT
teleop -> eval (smoke size, one seed), and the (env, seed) chains, the summary over seeds and the bound on processes
alive at once with the training and evaluation replaced by stand-ins."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from unified_vla.cli.demo import results_table  # here, not under the fixtures' patch of list_checkpoints
from unified_vla.recipes import budgets, chain, results
from unified_vla.recipes.results import run_results
from unified_vla.data.mixture import load_mixture
from unified_vla.errors import ConfigError
from unified_vla.training.checkpoint import list_checkpoints

# One training seed (the training is this file's cost; three seeds are planned and summarised without training
# below), seed 1 rather than the default 0 so that the lineage shows --set seed reached both runs.
SMOKE = budgets.ResultsBudget("smoke", episodes={env: 2 for env in budgets.RESULTS_DEMOS}, start_steps={env: 2 for env in budgets.RESULTS_DEMOS},
                               steps={env: 3 for env in budgets.RESULTS_DEMOS}, batch_size=2, start_lr=2e-3, lr=1e-3,
                               warmup_steps=1, eval_episodes=1, save_every=1, counterfactual_rooms=1, seeds=(1,),
                               start_min_lr_ratio={"uvla/MobileNav-v0": 1.0})
THREE_SEEDS = budgets.ResultsBudget(**{**SMOKE.__dict__, "seeds": (0, 1, 2)})
NAV, TABLETOP = "uvla/MobileNav-v0", "uvla/TabletopPickPlace-v0"


@pytest.fixture(scope="module")
def results_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    return out, run_results(SMOKE, "qwen-vla-tiny", out, num_envs=1)


def test_each_env_gets_its_own_demos_start_stage_sft_and_evaluation(results_run):
    out, summary = results_run
    assert [(row["stage"], row["steps"]) for row in summary["stages"]] == [
        (f"{phase} {env.removeprefix('uvla/').removesuffix('-v0')} seed 1", steps)
        for env in budgets.RESULTS_DEMOS for phase, steps in (("start", 2), ("sft", 3))]
    assert {row["seed"] for row in summary["evaluations"]} == {1}
    assert sorted((row["env"], row["split"]) for row in summary["evaluations"]) == sorted(
        (env, split) for env in budgets.RESULTS_DEMOS for split in ("train", "heldout", "counterfactual"))
    plain = [row for row in summary["evaluations"] if row["split"] != "counterfactual"]
    assert all(row["episodes"] == SMOKE.eval_episodes for row in plain)
    for row in summary["evaluations"]:  # one room, once per target: the blind bound is 1 / its targets
        if row["split"] == "counterfactual":
            assert row["episodes"] >= 1 and row["blind_bound"] == 1 / row["episodes"]
    assert json.loads((out / "summary.json").read_text())["evaluations"] == summary["evaluations"]
    for env_id, demos in budgets.RESULTS_DEMOS.items():
        name = env_id.removeprefix("uvla/").removesuffix("-v0").lower()
        info = json.loads((out / "data" / name / "meta" / "info.json").read_text())
        assert info["uvla_env"] == env_id and info["uvla_expert_noise"] == demos["noise"]
        assert info["uvla_episode_seeds"][0] == demos["seed"] and info["total_episodes"] == SMOKE.episodes[env_id]
        data = str((out / "data" / name).resolve())
        start_spec, _ = load_mixture(out / f"{name}_start.yaml")  # validated like a shipped mixture
        assert [(s.path, s.episode_frames, s.stages) for s in start_spec.datasets] == [(data, (0, 1), ("cpt",))]
        spec, _ = load_mixture(out / f"{name}.yaml")
        assert [(s.path, s.episode_frames, s.stages) for s in spec.datasets] == [(data, None, ("sft",))]
        start = list_checkpoints(out / f"start-{name}-seed1")[-1]
        assert start.name == f"step_{SMOKE.start_steps[env_id]:08d}"
        start_lineage = json.loads((start / "lineage.json").read_text())
        assert start_lineage["stage"] == "cpt" and start_lineage["config"]["lr"] == SMOKE.start_lr
        assert start_lineage["config"]["min_lr_ratio"] == SMOKE.start_min_lr_ratio.get(env_id, 0.1)  # else the config's
        assert start_lineage["config"]["seed"] == 1 and (out / f"start-{name}-seed1.log").is_file()
        sft = list_checkpoints(out / f"sft-{name}-seed1")[-1]
        assert sft.name == f"step_{SMOKE.steps[env_id]:08d}"
        lineage = json.loads((sft / "lineage.json").read_text())
        assert lineage["stage"] == "sft" and lineage["config"]["branch"] == "teleop" and lineage["config"]["seed"] == 1
        assert lineage["config"]["lr"] == SMOKE.lr and lineage["config"]["batch_size"] == SMOKE.batch_size
        assert lineage["parent"]["stage"] == "cpt" and f"start-{name}-seed1" in lineage["parent"]["path"]
        assert (sft / "eval" / f"{env_id.replace('/', '_')}-train.json").exists()
        rows = [row for row in summary["evaluations"] if row["env"] == env_id]
        assert {row["checkpoint"] for row in rows} == {str(sft)}
        # the chain's time: its env's collection (this call collected it) and both runs' training loops
        parts = [summary["collections"][env_id]["seconds"],
                 *(row["seconds"] for row in summary["stages"] if row["env"] == env_id)]
        assert all(part > 0 for part in parts) and all(row["seconds"] == pytest.approx(sum(parts)) for row in rows)


def test_a_rerun_keeps_complete_runs(results_run):
    out, first = results_run
    weights = {p: p.stat().st_mtime_ns for p in out.glob("*-*/checkpoints/*/model.safetensors")}
    assert len(weights) >= 4
    again = run_results(SMOKE, "qwen-vla-tiny", out, num_envs=1)
    assert {p: p.stat().st_mtime_ns for p in weights} == weights
    assert [r["successes"] for r in again["evaluations"]] == [r["successes"] for r in first["evaluations"]]
    assert [r["seconds"] for r in again["evaluations"]] == [r["seconds"] for r in first["evaluations"]]  # kept times


def test_an_interrupted_collection_is_redone_and_another_size_refused(tmp_path):
    from unified_vla.data.collect import SEEDS_INFO_KEY, collect
    from unified_vla.errors import ConfigError

    root = tmp_path / "nav"
    collect("uvla/MobileNav-v0", episodes=2, out=root)
    assert chain.collected(root, 2)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    with pytest.raises(ConfigError, match="2 episodes where this budget collects 3"):
        chain.collected(root, 3)
    del info[SEEDS_INFO_KEY]  # as a collection killed before its last write leaves it
    info_path.write_text(json.dumps(info))
    assert not chain.collected(root, 2)
    assert not chain.collected(tmp_path / "absent", 2)


def test_chains_run_in_order_side_by_side_and_a_failure_stops_its_chain(tmp_path):
    """Each env's jobs run one after another (the SFT needs its start stage); a failed job raises, naming it."""
    import sys

    from unified_vla.errors import ConfigError

    def job(label, code=0):
        marker = tmp_path / f"{label}.done"
        script = f"import pathlib, sys; pathlib.Path({str(marker)!r}).write_text(str(len(list(pathlib.Path({str(tmp_path)!r}).glob('*.done'))))); sys.exit({code})"
        return chain.TrainJob(label, tmp_path / label, steps=1, command=[sys.executable, "-c", script])

    chain.train_chains({"a": [job("a1"), job("a2")], "b": [job("b1")]})
    assert int((tmp_path / "a2.done").read_text()) > int((tmp_path / "a1.done").read_text())
    assert (tmp_path / "b1.done").exists() and (tmp_path / "a1.log").exists()
    with pytest.raises(ConfigError, match="c1.*exit 3"):
        chain.train_chains({"c": [job("c1", code=3), job("c2")]})
    assert not (tmp_path / "c2.done").exists()


# ---------------------------------------------------------------- (env, seed) chains, without training
def test_each_env_and_seed_gets_its_own_chain_with_the_seed_on_both_runs(tmp_path):
    mixtures = {env: (tmp_path / f"{env[5:9]}_start.yaml", tmp_path / f"{env[5:9]}.yaml") for env in budgets.RESULTS_DEMOS}
    chains = results.results_chains(THREE_SEEDS, "qwen-vla-tiny", tmp_path, mixtures)
    # seed-major: every env's seed 0 first, so an interrupted run holds whole seeds
    assert list(chains) == [(env, seed) for seed in (0, 1, 2) for env in budgets.RESULTS_DEMOS]
    for (env, seed), (start, sft) in chains.items():
        name = results.env_run_name(env)
        assert (start.run_dir, sft.run_dir) == (tmp_path / f"start-{name}-seed{seed}", tmp_path / f"sft-{name}-seed{seed}")
        for job in (start, sft):
            pairs = list(zip(job.command, job.command[1:]))
            assert [value for flag, value in pairs if flag == "--set" and value.startswith("seed=")] == [f"seed={seed}"]
        assert start.command[start.command.index("--mixture") + 1] == str(mixtures[env][0])
        assert sft.command[sft.command.index("--mixture") + 1] == str(mixtures[env][1])
        assert sft.command[sft.command.index("--init") + 1] == str(start.run_dir)  # the seed's own start stage
        assert (start.steps, sft.steps) == (THREE_SEEDS.start_steps[env], THREE_SEEDS.steps[env])
    assert len({job.run_dir for chain_ in chains.values() for job in chain_}) == 2 * 3 * len(budgets.RESULTS_DEMOS)


def test_the_results_budget_trains_three_seeds_and_results_rl_starts_from_its_first():
    assert budgets.RESULTS_BUDGET.seeds == (0, 1, 2)
    assert results.run_dirs(Path("r"), NAV, budgets.RESULTS_BUDGET.seeds[0])[1] == Path("r/sft-mobilenav-seed0")


# Per (env, seed, split) the successes of 10 episodes the stand-in evaluation reports: the summary's mean and std
# over seeds must be those of these rates.
SUCCESSES = {(NAV, "train"): [7, 9, 9], (NAV, "heldout"): [1, 2, 2], (TABLETOP, "train"): [4, 0, 8],
             (TABLETOP, "heldout"): [0, 0, 0]}


@pytest.fixture
def three_seeds(monkeypatch, tmp_path):
    """run_results at three seeds with collection, training and evaluation replaced: what it planned and wrote."""
    summary, planned = _stubbed_results(monkeypatch, tmp_path, jobs=2)
    return tmp_path, summary, planned


def _stubbed_results(monkeypatch, tmp_path, **options):
    """``run_results(THREE_SEEDS, ..., **options)`` with collection, training and evaluation replaced by stand-ins:
    its summary and what it handed ``train_chains`` (the chains and ``jobs``)."""
    from unified_vla.evaluation.stats import wilson_interval

    planned = {}
    collection_seconds = {NAV: 30.0, TABLETOP: 40.0}
    stage_seconds = {"start": 100.0, "sft": 1000.0}

    def train_chains(chains, jobs=None):
        planned.update(chains=chains, jobs=jobs)

    def evaluate_checkpoint(checkpoint, env_ids, episodes, num_envs, counterfactual_rooms=0):
        seed = int(checkpoint.parent.parent.name.rsplit("seed", 1)[1])  # OUT/sft-<name>-seed<K>/checkpoints/step_3
        return [{"env": env_ids[0], "split": split, "episodes": 10, "successes": k[seed], "success_rate": k[seed] / 10,
                 "ci95": list(wilson_interval(k[seed], 10)), "execute_steps": 4}
                for (env, split), k in SUCCESSES.items() if env == env_ids[0]]

    monkeypatch.setattr(results, "collect_env_demos", lambda env, data, episodes, num_envs: collection_seconds[env])
    monkeypatch.setattr(results, "train_chains", train_chains)
    monkeypatch.setattr(results, "evaluate_checkpoint", evaluate_checkpoint)
    monkeypatch.setattr(results, "final_loss", lambda checkpoint: 0.5)
    monkeypatch.setattr(results, "train_seconds", lambda checkpoint: stage_seconds[checkpoint.parent.parent.name.split("-")[0]])
    monkeypatch.setattr("unified_vla.training.checkpoint.list_checkpoints", lambda run: [run / "checkpoints" / "step_3"])
    summary = results.run_results(THREE_SEEDS, "qwen-vla-tiny", tmp_path, num_envs=1, **options)
    return summary, planned


def test_nproc_splits_the_batch_over_the_processes_of_each_run(tmp_path):
    mixtures = {NAV: (tmp_path / "nav_start.yaml", tmp_path / "nav.yaml")}
    budget = budgets.ResultsBudget(**{**THREE_SEEDS.__dict__, "batch_size": 32})
    one, two = (results.results_chains(budget, "qwen-vla-tiny", tmp_path, mixtures, nproc=n) for n in (1, 2))
    for jobs_one, jobs_two in zip(one.values(), two.values(), strict=True):
        for single, parallel in zip(jobs_one, jobs_two, strict=True):
            assert "--nproc" not in single.command
            assert parallel.command[parallel.command.index("--nproc") + 1] == "2"
            batches = [[v for f, v in zip(job.command, job.command[1:]) if f == "--set" and v.startswith("batch_size=")]
                       for job in (single, parallel)]
            assert batches == [["batch_size=32"], ["batch_size=16"]]  # the same global batch
            drop = {"--nproc", "2", "batch_size=32", "batch_size=16"}  # everything else is the same command
            assert [a for a in single.command if a not in drop] == [a for a in parallel.command if a not in drop]
    with pytest.raises(ConfigError) as err:
        results.results_chains(budget, "qwen-vla-tiny", tmp_path, mixtures, nproc=3)
    assert err.value.field == "--nproc" and "32" in str(err.value)


def test_one_env_on_two_processes_runs_its_chains_one_at_a_time_on_two_cores(monkeypatch, tmp_path):
    monkeypatch.setattr(results, "available_cores", lambda: 2)
    summary, planned = _stubbed_results(monkeypatch, tmp_path, envs=[NAV], nproc=2)
    assert planned["jobs"] == 1 and list(planned["chains"]) == [f"MobileNav seed {seed}" for seed in (0, 1, 2)]
    assert all("--nproc" in job.command for jobs in planned["chains"].values() for job in jobs)
    assert {row["env"] for row in summary["evaluations"]} == {NAV} and list(summary["collections"]) == [NAV]
    assert summary["nproc"] == 2 and summary["wall_seconds"] >= 0
    assert all(row["eval_seconds"] >= 0 for row in summary["evaluations"])


def test_an_env_results_does_not_train_is_refused_before_anything_runs(monkeypatch, tmp_path):
    with pytest.raises(ConfigError) as err:
        _stubbed_results(monkeypatch, tmp_path, envs=["uvla/MobileNav-v9"])
    assert err.value.field == "--env" and "uvla/MobileNav-v9" in str(err.value)
    with pytest.raises(ConfigError) as err:  # THREE_SEEDS' batch of 2 does not split over 4 processes
        _stubbed_results(monkeypatch, tmp_path, nproc=4)
    assert err.value.field == "--nproc"
    assert not (tmp_path / "summary.json").exists()


def test_the_summary_holds_every_seeds_row_and_the_mean_and_sample_std_over_seeds(three_seeds):
    import statistics

    out, summary, planned = three_seeds
    assert planned["jobs"] == 2 and list(planned["chains"]) == [
        f"{short} seed {seed}" for seed in (0, 1, 2) for short in ("TabletopPickPlace", "MobileNav")]
    assert sorted((row["env"], row["split"], row["seed"]) for row in summary["evaluations"]) == sorted(
        (env, split, seed) for env, split in SUCCESSES for seed in (0, 1, 2))
    for row in summary["evaluations"]:
        name = results.env_run_name(row["env"])
        assert row["successes"] == SUCCESSES[(row["env"], row["split"])][row["seed"]]
        assert row["checkpoint"] == str(out / f"sft-{name}-seed{row['seed']}" / "checkpoints" / "step_3")
        assert row["seconds"] == {NAV: 30.0, TABLETOP: 40.0}[row["env"]] + 100.0 + 1000.0  # collection + both runs
    groups = {(g["env"], g["split"]): g for g in summary["across_seeds"]}
    assert set(groups) == set(SUCCESSES)
    nav = groups[(NAV, "train")]
    assert nav["seeds"] == [0, 1, 2] and nav["success_rates"] == [0.7, 0.9, 0.9]
    assert nav["mean"] == pytest.approx(2.5 / 3) and nav["std"] == pytest.approx(0.11547005, abs=1e-8)  # ddof=1
    tabletop = groups[(TABLETOP, "train")]
    assert tabletop["mean"] == pytest.approx(0.4) and tabletop["std"] == pytest.approx(0.4)  # sqrt((.16+.16)/2)
    assert tabletop["std"] != pytest.approx(statistics.pstdev([0.4, 0.0, 0.8]))  # sample, not population
    assert groups[(TABLETOP, "heldout")]["std"] == 0.0 and "sample" in summary["std"]
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summary))
    assert [(row["phase"], row["seconds"]) for row in summary["stages"][:2]] == [("start", 100.0), ("sft", 1000.0)]


def test_one_seed_has_a_zero_std_and_its_own_row():
    rows = [{"seed": 3, "env": NAV, "split": "train", "success_rate": 0.25}]
    assert results.across_seeds(rows) == [{"env": NAV, "split": "train", "seeds": [3], "success_rates": [0.25],
                                           "mean": 0.25, "std": 0.0}]


def test_the_printed_table_shows_mean_and_std_beside_every_seed(three_seeds):
    from rich.console import Console

    _, summary, _ = three_seeds
    console = Console(record=True, width=300)
    console.print(results_table(summary))
    text = console.export_text()
    nav_train = next(line for line in text.splitlines() if "MobileNav" in line and "train" in line)
    assert "83.3% ± 11.5%" in nav_train and "7/10 (70%)" in nav_train and nav_train.count("9/10 (90%)") == 2
    assert "40.0% ± 40.0%" in text and "3 training seeds" in text
    assert "18.8 min" in text and "19.0 min" in text  # (30 + 1100) s and (40 + 1100) s per seed


def test_the_fresh_layout_owns_the_seed_runs_and_logs(tmp_path):
    from unified_vla.recipes.demo import demo_layout

    layout = demo_layout()
    for folder in ("start-mobilenav-seed0", "sft-tabletoppickplace-seed2", "sft-mobilenav"):
        (tmp_path / folder).mkdir()
        assert layout.owns(tmp_path / folder), folder
    for file in ("sft-mobilenav-seed1.log", "start-tabletoppickplace-seed0.log"):
        (tmp_path / file).write_text("log")
        assert layout.owns(tmp_path / file), file
    (tmp_path / "sft-mobilenav-seedx").mkdir()
    assert not layout.owns(tmp_path / "sft-mobilenav-seedx")


def test_a_collections_seconds_are_recorded_and_kept_with_its_demos(tmp_path, monkeypatch):
    data = tmp_path / "data" / "mobilenav"
    data.parent.mkdir()
    collected = []
    monkeypatch.setattr(results, "collect_demos", lambda env, root, *args, **kwargs: collected.pop(0))
    collected.append(False)  # kept from a run that recorded no time
    assert results.collect_env_demos(NAV, data, 2, 1) is None
    collected.append(True)
    first = results.collect_env_demos(NAV, data, 2, 1)
    assert first is not None and first >= 0
    collected.append(False)  # kept: its recorded time, not this call's
    assert results.collect_env_demos(NAV, data, 2, 1) == first


# ---------------------------------------------------------------- at most `jobs` processes at once
class FakeProcess:
    """A stand-in ``subprocess.Popen``: alive until polled ``polls`` times, then exits with its run's code."""

    alive: list = []
    most_alive = 0
    started: list = []
    terminated: list = []
    codes: dict = {}

    def __init__(self, command, stdout=None, stderr=None):
        self.label = command[-1]
        self.polls = 1 if FakeProcess.codes.get(self.label) else 3  # a failing run ends first, the others still alive
        FakeProcess.alive.append(self)
        FakeProcess.started.append(self.label)
        FakeProcess.most_alive = max(FakeProcess.most_alive, len(FakeProcess.alive))

    def poll(self):
        if self not in FakeProcess.alive:
            return FakeProcess.codes.get(self.label, 0)
        self.polls -= 1
        if self.polls > 0:
            return None
        FakeProcess.alive.remove(self)
        return FakeProcess.codes.get(self.label, 0)

    def terminate(self):
        FakeProcess.terminated.append(self.label)
        FakeProcess.alive.remove(self)


@pytest.fixture
def fake_processes(monkeypatch):
    FakeProcess.alive, FakeProcess.most_alive, FakeProcess.started = [], 0, []
    FakeProcess.terminated, FakeProcess.codes = [], {}
    monkeypatch.setattr(chain.subprocess, "Popen", FakeProcess)
    monkeypatch.setattr(chain.time, "sleep", lambda seconds: None)
    return FakeProcess


def _fake_chains(tmp_path, count: int) -> dict[str, list[chain.TrainJob]]:
    return {f"c{i}": [chain.TrainJob(f"c{i} {phase}", tmp_path / f"c{i}-{phase}", 1, ["uvla", f"c{i} {phase}"])
                      for phase in ("start", "sft")] for i in range(count)}


@pytest.mark.parametrize("jobs", [1, 2, 3])
def test_train_chains_never_has_more_than_jobs_processes_alive(tmp_path, fake_processes, jobs):
    chain.train_chains(_fake_chains(tmp_path, 6), jobs=jobs)
    assert fake_processes.most_alive == jobs  # side by side up to the bound, never past it
    assert len(fake_processes.started) == 12 and not fake_processes.alive
    for i in range(6):  # each chain's SFT after its start stage
        assert fake_processes.started.index(f"c{i} start") < fake_processes.started.index(f"c{i} sft")
    assert fake_processes.started[:jobs] == [f"c{i} start" for i in range(jobs)]  # in the mapping's order


def test_train_chains_defaults_to_one_process_per_core(tmp_path, fake_processes, monkeypatch):
    monkeypatch.setattr(chain, "available_cores", lambda: 2)
    chain.train_chains(_fake_chains(tmp_path, 6))
    assert fake_processes.most_alive == 2


def test_a_failed_run_stops_the_running_chains_and_starts_no_more(tmp_path, fake_processes):
    fake_processes.codes["c0 start"] = 3
    with pytest.raises(ConfigError, match="c0 start.*exit 3"):
        chain.train_chains(_fake_chains(tmp_path, 6), jobs=2)
    assert fake_processes.started == ["c0 start", "c1 start"] and fake_processes.terminated == ["c1 start"]


def test_train_chains_refuses_fewer_than_one_job(tmp_path, fake_processes):
    with pytest.raises(ConfigError) as err:
        chain.train_chains(_fake_chains(tmp_path, 1), jobs=0)
    assert err.value.field == "--jobs" and not fake_processes.started


def test_the_cli_takes_env_and_nproc_only_with_results(tmp_path):
    """--nproc only with --results; --env with --results or --results-rl --sft-from (tests/test_results_rl.py)."""
    from typer.testing import CliRunner

    from unified_vla.cli.main import app

    out = tmp_path / "out"
    for extra in (["--env", NAV], ["--nproc", "2"]):
        result = CliRunner().invoke(app, ["demo", "--quick", *extra, "--out", str(out)])
        assert result.exit_code == 2 and "only with --results" in result.output, extra
    result = CliRunner().invoke(app, ["demo", "--results", "--env", "uvla/Nowhere-v0", "--out", str(out)])
    assert result.exit_code == 2 and "uvla/Nowhere-v0" in result.output and NAV in result.output
    assert not out.exists()  # refused before the folder is marked
