"""Counterfactual evaluation (``uvla eval --counterfactual``): every room once per target it may name.

The runner is checked against two scripted policies built from the env's own expert: one that reads the
instruction (drives to / picks what it names: ~100%) and one that ignores it (always the room's first
target: never above the blind bound, and never two different targets in one room). Both see only
observations, as a checkpoint does; they plan in a private copy of each episode's env (``ShadowExpert``).
"""

from __future__ import annotations

import json
import types

import gymnasium as gym
import numpy as np
import pytest

import unified_vla.envs  # noqa: F401  (registers the ids)
from unified_vla.envs.experts import make_expert
from unified_vla.errors import ConfigError
from unified_vla.evaluation import counterfactual
from unified_vla.evaluation.runner import EVAL_SEED_BASE

NAV = "uvla/MobileNav-v0"
TABLETOP = "uvla/TabletopPickPlace-v0"


class ShadowExpert:
    """The env's scripted expert as an evaluated policy (``num_envs`` 1).

    A policy gets observations only, and the expert plans from simulator ground truth, so each episode is
    replayed in a private copy of the env: its room is found by its first image among the evaluated rooms',
    the target by resetting that room with each ``target`` option until the instruction matches (or, with
    ``fixed_target``, that target whatever the instruction says), and the copy is kept in step by executing
    what the runner executes (MuJoCo is deterministic; the copy's state is checked at every decision).
    """

    def __init__(self, env_id: str, rooms: int, split: str = "train", fixed_target: int | None = None) -> None:
        from unified_vla.envs.registration import suite_spec

        self.env = gym.make(env_id, split=split).unwrapped
        body = self.env.embodiment
        self.processor = types.SimpleNamespace(chunk_steps=lambda body: body.chunk_size)
        self.expert = make_expert(self.env, chunk_size=body.chunk_size)
        self.steps = suite_spec(env_id).execute_steps(body.chunk_size)
        self.scope = counterfactual.target_scope(split)
        self.fixed_target = fixed_target
        self.rooms = {}
        for room in range(rooms):
            obs, _ = self.env.reset(seed=EVAL_SEED_BASE + room, options={"scope": self.scope})
            self.rooms[self._key(obs)] = EVAL_SEED_BASE + room
        self.expected_state = None
        self.decisions = 0

    @staticmethod
    def _key(obs) -> bytes:
        return b"".join(np.asarray(image).tobytes() for _, image in sorted(obs["images"].items()))

    def _start(self, obs) -> None:
        seed = self.rooms[self._key(obs)]
        if self.fixed_target is not None:
            self.env.reset(seed=seed, options={"target": self.fixed_target, "scope": self.scope})
            return
        for k in range(8):
            shadow, info = self.env.reset(seed=seed, options={"target": k, "scope": self.scope})
            if shadow["instruction"] == obs["instruction"]:
                return
            assert k < info["targets"], f"no target of room {seed} is named {obs['instruction']!r}"

    def predict_batch(self, observations):
        (obs,) = observations
        starting = self._key(obs) in self.rooms and (self.expected_state is None
                                                     or not np.array_equal(obs["state"], self.expected_state))
        if starting:
            self._start(obs)
        else:
            assert np.array_equal(obs["state"], self.expected_state), "the private copy left the evaluated episode"
        plan = self.expert.act()  # [chunk, c] from the copy's ground truth
        for action in plan[: self.steps]:
            shadow, *_ = self.env.step(action)
        self.expected_state = shadow["state"]
        self.decisions += 1
        return [plan]

    def close(self) -> None:
        self.env.close()


def run(env_id: str, rooms: int, split: str = "train", fixed_target: int | None = None) -> dict:
    policy = ShadowExpert(env_id, rooms, split, fixed_target)
    try:
        return counterfactual.counterfactual_evaluate(policy, env_id, rooms, dataset="expert", split=split,
                                                      progress=False)
    finally:
        policy.close()


@pytest.mark.parametrize("env_id,rooms", [(NAV, 4), (TABLETOP, 3)])
def test_the_expert_that_reads_the_instruction_reaches_every_target_and_a_blind_one_stays_under_the_bound(env_id, rooms):
    expert, blind = run(env_id, rooms), run(env_id, rooms, fixed_target=0)
    for summary in (expert, blind):
        assert summary["rooms"] == rooms and summary["pairs"] == len(summary["records"]) > rooms  # rooms hold 2+ targets
        assert summary["blind_bound"] == pytest.approx(rooms / summary["pairs"])
        assert [(r["room"], r["target"]) for r in summary["records"]] == \
            [(room["room"], k) for room in summary["per_room"] for k in range(room["targets"])]
    assert [r["instruction"] for r in expert["records"]] == [r["instruction"] for r in blind["records"]]
    # the expert, reading the target: every pair, and two or more targets in every room that offers them
    assert expert["success_rate"] >= 0.9, expert["records"]
    offering = sum(room["targets"] >= 2 for room in expert["per_room"])
    assert expert["reached_two_or_more"]["rooms"] == offering and expert["reached_two_or_more"]["of_offering"] == 1.0
    # ignoring the instruction: one target per room at most, so at most the blind bound, and its failures end
    # at the object it always goes to (another one than named)
    assert blind["success_rate"] <= blind["blind_bound"] + 1e-9
    assert blind["success_rate"] >= blind["blind_bound"] - 1.5 / blind["pairs"]  # it does reach its target
    assert blind["reached_two_or_more"]["rooms"] == 0
    assert all(not r["success"] for r in blind["records"] if r["target"] != 0)
    assert blind["failures"]["another object"] >= blind["pairs"] - rooms - 1
    assert blind["ci95"][0] <= blind["success_rate"] <= blind["ci95"][1]


def test_results_json_holds_per_pair_outcomes_and_heldout_scores_templates_and_pairs_apart(tmp_path):
    summary = run(NAV, 3, split="heldout")
    assert summary["split"] == "heldout" and summary["scope"] == "all"  # every landmark, held-out templates
    groups = summary["groups"]
    assert set(groups) == {"heldout template, train pair", "heldout template and pair"}
    assert sum(g["episodes"] for g in groups.values()) == summary["pairs"]
    assert all(g["episodes"] >= 1 and len(g["ci95"]) == 2 for g in groups.values())
    assert summary["success_rate"] >= 0.9
    record = summary["records"][0]
    assert {"room", "target", "seed", "instruction", "success", "decisions", "goal", "heldout_pair", "at"} <= set(record)
    path = counterfactual.save_results(summary, tmp_path / "cf.json")
    assert json.loads(path.read_text())["records"] == summary["records"]


def test_tabletop_target_option_gives_the_same_room_for_every_target():
    """``reset(options={"target": k})``: the same colours, layout and start for every k, another cube or square
    named; k = 0 is the plain reset's (cube_a on pad_a); the split's pairs only unless ``scope`` is ``all``."""
    from unified_vla.envs.tabletop import INSTRUCTIONS, TabletopPickPlaceEnv

    def room(env):
        return (dict(env.colours), [env.pad_position(p).tolist() for p in ("pad_a", "pad_b")],
                [env.cube_position(c).tolist() for c in ("cube_a", "cube_b")], env.hand_position().tolist())

    for split, scope in (("train", "split"), ("heldout", "split"), ("heldout", "all")):
        env = TabletopPickPlaceEnv(split=split)
        several = 0
        for seed in range(6):
            plain, plain_info = env.reset(seed=seed)
            layout, image = room(env), plain["images"]["third_person"].copy()
            assert (env.target_cube, env.target_pad) == ("cube_a", "pad_a")
            _, info = env.reset(seed=seed, options={"scope": scope})
            named = set()
            for k in range(info["targets"]):
                obs, info = env.reset(seed=seed, options={"target": k, "scope": scope})
                assert room(env) == layout and np.array_equal(obs["images"]["third_person"], image)
                cube, pad = env.colours[env.target_cube], env.colours[env.target_pad]
                assert f"{cube} " in obs["instruction"] and any(f"{pad} {w}" in obs["instruction"] for w in ("square", "tile"))
                assert info["goal"] == f"{cube} cube on the {pad} square"
                assert scope == "all" or INSTRUCTIONS.allows(split, (cube, pad))
                assert info["heldout_pair"] == ((cube, pad) in INSTRUCTIONS.heldout_pairs)
                np.testing.assert_array_equal(env.privileged()["cube"], env.cube_position(env.target_cube))
                np.testing.assert_array_equal(env.privileged()["pad"], env.pad_position(env.target_pad))
                if k == 0:
                    assert obs["instruction"] == plain["instruction"]
                named.add((env.target_cube, env.target_pad))
            assert len(named) == info["targets"]
            if scope == "all":
                assert info["targets"] == 4
            several += len(named) >= 2
        assert several >= (1 if (split, scope) == ("heldout", "split") else 5)
        env.close()


def test_mobile_nav_scope_all_names_every_landmark_in_the_same_room():
    from unified_vla.envs.mobile_nav import MobileNavEnv

    env = MobileNavEnv(split="heldout")
    for seed in range(4):
        _, info = env.reset(seed=seed, options={"scope": "all"})
        assert info["targets"] == 3
        goals, starts = set(), set()
        for k in range(3):
            _, info = env.reset(seed=seed, options={"target": k, "scope": "all"})
            goals.add(info["goal"])
            starts.add(tuple(env.pose()))
        assert len(goals) == 3 and len(starts) == 1
    env.close()


def test_bad_counterfactual_input_is_one_line_naming_the_field():
    class Still:
        processor = types.SimpleNamespace(chunk_steps=lambda body: body.chunk_size)

        def predict_batch(self, observations):
            raise AssertionError("never reached")

    with pytest.raises(ConfigError) as err:
        counterfactual.counterfactual_evaluate(Still(), "uvla/HighwayParking-v0", 2, dataset="x", progress=False)
    assert err.value.field == "--env" and "\n" not in str(err.value)
    with pytest.raises(ConfigError) as err:
        counterfactual.counterfactual_evaluate(Still(), NAV, 0, dataset="x", progress=False)
    assert err.value.field == "--episodes"
    from unified_vla.envs.mobile_nav import MobileNavEnv

    env = MobileNavEnv()
    with pytest.raises(ConfigError) as err:
        env.reset(seed=0, options={"scope": "everything"})
    assert err.value.field == "scope"
    env.close()


def test_uvla_eval_counterfactual_writes_the_report(tiny_nav_sft, tmp_path):
    from typer.testing import CliRunner

    from unified_vla.cli.main import app

    out = tmp_path / "cf.json"
    result = CliRunner().invoke(app, ["eval", str(tiny_nav_sft), "--env", NAV, "--episodes", "2", "--counterfactual",
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads(out.read_text())
    assert summary["counterfactual"] and summary["rooms"] == 2 and summary["pairs"] == len(summary["records"])
    assert "blind bound" in result.output and "reached 2+ targets" in result.output


class Still:
    """Never moves: every episode runs to the time limit and ends where it started."""

    processor = types.SimpleNamespace(chunk_steps=lambda body: body.chunk_size)

    def predict_batch(self, observations):
        return [np.zeros((8, 3)) for _ in observations]


def test_envs_running_different_targets_at_once_run_the_pair_each_record_names():
    """With 2 envs, the two running episodes usually name different targets: each is reset with its own options."""
    summary = counterfactual.counterfactual_evaluate(Still(), NAV, 2, dataset="x", num_envs=2, progress=False)
    env = gym.make(NAV).unwrapped
    for record in summary["records"]:
        obs, info = env.reset(seed=record["seed"], options={"target": record["target"], "scope": "split"})
        assert (record["instruction"], record["goal"]) == (obs["instruction"], info["goal"])
        assert record["at"] == "nowhere" and record["reached"] == "" and not record["success"]
    env.close()
    assert summary["failures"] == {"named target": 0, "another object": 0, "nowhere": summary["pairs"]}


def test_where_an_episode_ended_tells_the_named_target_from_another_object():
    from unified_vla.envs import rendering  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
    import mujoco

    from unified_vla.envs.mobile_nav import AT_NAMED, AT_NOWHERE, AT_OTHER, SUCCESS_RADIUS, MobileNavEnv
    from unified_vla.envs.tabletop import CUBE_HALF, TabletopPickPlaceEnv

    nav = MobileNavEnv()
    nav.reset(seed=3)
    other = next(i for i in range(3) if i != nav.target)
    qpos = nav._qpos
    assert nav.ending(False) == ("", AT_NOWHERE)  # at the start
    for landmark, expected in ((other, AT_OTHER), (nav.target, AT_NAMED)):
        xy = nav.landmarks[landmark]["xy"]
        nav.data.qpos[qpos] = [xy[0] - 0.9 * SUCCESS_RADIUS, xy[1], 0.0]
        mujoco.mj_forward(nav.model, nav.data)
        name = f"{nav.landmarks[landmark]['colour']} {nav.landmarks[landmark]['kind']}"
        assert nav.ending(landmark == nav.target) == (name, expected)
    nav.close()

    table = TabletopPickPlaceEnv()
    table.reset(seed=4)

    def put(cube, pad):
        adr = table._cube_qpos[cube]
        xy = table.pad_position(pad)[:2]
        table.data.qpos[adr : adr + 7] = [xy[0], xy[1], CUBE_HALF, 1, 0, 0, 0]
        mujoco.mj_forward(table.model, table.data)

    assert table.ending(False) == ("", AT_NOWHERE)
    put("cube_b", "pad_a")  # the wrong cube on the named square, released
    assert table.ending(False) == (f"{table.colours['cube_b']} cube on the {table.colours['pad_a']} square", AT_OTHER)
    table.reset(seed=4)
    put("cube_a", "pad_b")  # the named cube on the wrong square
    assert table.ending(False)[1] == AT_OTHER
    table.reset(seed=4, options={"target": 0})
    adr = table._cube_qpos["cube_a"]
    table.data.qpos[adr : adr + 2] += 0.05  # the named cube pushed off its start, not on any square
    mujoco.mj_forward(table.model, table.data)
    assert table.ending(False) == ("", AT_NAMED)
    table.close()
