"""The OMPL baseline on obstacle scenes: the policy's episodes with their boxes, collision-free
executed paths in an independent dense C MuJoCo re-check, and the failure causes."""

from __future__ import annotations

import dataclasses
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_ur5.baselines import ompl_sweep
from mjx_ur5.baselines.collision import CollisionChecker, densify
from mjx_ur5.baselines.pipeline import BaselineConfig, OmplBaseline
from mjx_ur5.baselines.planner import PlannerConfig
from mjx_ur5.env import EnvConfig, make_env, obstacles
from mjx_ur5.env.config import scene_path
from mjx_ur5.env.targets import held_out_episodes, target_set_keys, valid_target_set_keys

SCENES = ("pillar.xml", "clutter.xml")
SEED = 2
NUM_TARGETS = 3
DENSE_STEP = 0.002   # rad between re-checked states: 5x finer than the planner's edges
HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])


@dataclasses.dataclass
class Scene:
    env: object
    episodes: dict
    baseline: OmplBaseline


_BUILT: dict[str, Scene] = {}


def _scene(scene_file: str) -> Scene:
    """The env, held-out episodes and baseline of a scene, built once per test session."""
    if scene_file not in _BUILT:
        env = make_env(scene=scene_file)
        _BUILT[scene_file] = Scene(env, held_out_episodes(env, SEED, NUM_TARGETS),
                                   OmplBaseline(BaselineConfig(env=env.cfg)))
    return _BUILT[scene_file]


@pytest.fixture(scope="module", params=SCENES)
def scene(request):
    return _scene(request.param)


# --- held-out episodes ------------------------------------------------------------------------
class _FakeState(NamedTuple):
    info: dict


class _FakeEnv:
    """An obstacle 'env' whose reset is valid where ``valid(key)`` says: enough to test the
    key filter without compiling the real reset."""

    has_obstacles = True

    def __init__(self, valid):
        self.valid = valid

    def reset(self, key):
        return _FakeState({"target_valid": self.valid(key)})


def test_valid_keys_are_the_first_valid_ones_of_the_key_stream():
    every_third = _FakeEnv(lambda k: (jax.random.bits(k) % 3 == 0).astype(jnp.float32))
    stream = np.asarray(target_set_keys(SEED, 400))
    wanted = stream[np.asarray(jax.vmap(every_third.valid)(stream)) > 0]
    # ~1/3 valid: the first draw (n + n / 8 + 16 keys) falls short and is doubled.
    for n in (5, 40):
        keys = np.asarray(valid_target_set_keys(every_third, SEED, n))
        np.testing.assert_array_equal(keys, wanted[:n])
    np.testing.assert_array_equal(valid_target_set_keys(every_third, SEED, 40),
                                  valid_target_set_keys(every_third, SEED, 40))
    # Free space: every key is valid, and the set is target_set_keys itself.
    np.testing.assert_array_equal(valid_target_set_keys(make_env(), SEED, 7),
                                  target_set_keys(SEED, 7))
    with pytest.raises(ValueError, match="num_targets"):
        valid_target_set_keys(every_third, SEED, 0)


def test_held_out_episodes_are_env_resets_with_their_boxes(scene):
    env, episodes = scene.env, scene.episodes
    k = env.scene_obstacles.count
    assert episodes["obstacles"].shape == (NUM_TARGETS, k, 7)
    np.testing.assert_array_equal(episodes["target_valid"], np.ones(NUM_TARGETS))
    keys = valid_target_set_keys(env, SEED, NUM_TARGETS)
    reset = jax.jit(env.reset)
    for i in range(NUM_TARGETS):
        state = reset(keys[i])
        assert float(state.info["target_valid"]) == 1.0
        np.testing.assert_allclose(episodes["target"][i], state.pipeline_state.mocap_pos[0],
                                   atol=1e-6)
        np.testing.assert_allclose(episodes["start_q"][i],
                                   state.pipeline_state.qpos[env.arm_qpos_index], atol=1e-6)
        np.testing.assert_allclose(episodes["obstacles"][i], state.info["obstacles"], atol=1e-6)
    if env.scene_obstacles.random_names:   # the boxes differ from episode to episode
        assert np.abs(np.diff(episodes["obstacles"], axis=0)).max() > 1e-2


# --- the dense re-check -----------------------------------------------------------------------
class _Reference:
    """Independent test of arm-obstacle and arm-table contact: exact signed distances of
    every arm geom to every obstacle and the table (``mj_geomDistance``, no broadphase), in a
    fresh C MuJoCo model of the scene with the episode's boxes placed."""

    def __init__(self, scene_file: str, boxes: np.ndarray):
        self.model = mujoco.MjModel.from_xml_path(str(scene_path(EnvConfig(scene=scene_file))))
        self.data = mujoco.MjData(self.model)
        found = obstacles.SceneObstacles.from_model(self.model)
        obstacles.set_boxes_in_mujoco(self.model, self.data, found,
                                      np.asarray(boxes)[len(found.static_names):])
        geom = lambda n: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        arm = obstacles.ArmGeometry.from_model(self.model)
        self.arm = [geom(n) for n in arm.capsule_names]
        self.others = [geom(n) for n in (*found.static_names, "table")] + \
            [int(g) for g in found.random_geoms]

    def least_distance(self, q: np.ndarray) -> float:
        self.data.qpos[:6] = q
        mujoco.mj_kinematics(self.model, self.data)
        return min(mujoco.mj_geomDistance(self.model, self.data, a, b, 0.05, None)
                   for a in self.arm for b in self.others)


def test_executed_paths_are_collision_free_in_a_dense_recheck(scene):
    episodes, baseline = scene.episodes, scene.baseline
    successes = 0
    for i in range(NUM_TARGETS):
        boxes = episodes["obstacles"][i]
        row = baseline.run_episode(episodes["start_q"][i], episodes["target"][i],
                                   PlannerConfig(time_limit=1.0), boxes)
        assert row["failure"] not in ("collision", "no_ik"), row["failure_detail"]
        assert row["executed_collision"] is False and row["collision_step"] is None
        successes += bool(row["success"])
        if baseline.last_path is None:
            continue
        reference = _Reference(scene.env.cfg.scene, boxes)
        planned = densify(baseline.last_path, DENSE_STEP)
        executed = densify(baseline.last_rollout.q, DENSE_STEP)
        least = min(reference.least_distance(q) for q in np.concatenate([planned, executed]))
        assert least > 0.0
        # The path's states, each checked by the planner, keep its margin.
        assert min(reference.least_distance(q) for q in baseline.last_path) >= \
            baseline.planning_margin - 1e-4
        assert row["min_obstacle_clearance"] > 0 and row["min_clearance"] > 0
        # The re-check's own clearance agrees with the reference at the executed states.
        executed_least = min(reference.least_distance(q) for q in baseline.last_rollout.q)
        assert row["min_clearance"] <= executed_least + 1e-4
    assert successes >= NUM_TARGETS - 1


def test_boxes_are_placed_with_their_bounding_volumes():
    """A box grown past its XML size is seen where it reaches beyond that size; boxes standing
    on the table (and on each other) are not the arm's collisions; the static rows must be
    the scene's own."""
    checker = CollisionChecker(EnvConfig(scene="clutter.xml"))
    checker.data.qpos[:6] = HOME
    mujoco.mj_kinematics(checker.model, checker.data)
    tip = checker.data.site_xpos[mujoco.mj_name2id(checker.model, mujoco.mjtObj.mjOBJ_SITE,
                                                   "end_effector")].copy()
    far = [[0.5, 0.3, 0.1, 0.05, 0.05, 0.1, 0.0], [0.5, 0.36, 0.1, 0.05, 0.05, 0.1, 0.4]]
    for gap, valid in ((-0.003, False), (0.003, True)):
        top = tip[2] - gap   # a box from the table top to just above / below the tip
        checker.set_obstacles(np.array([[*tip[:2], top / 2, 0.05, 0.05, top / 2, 0.3], *far]))
        assert checker.is_valid(HOME) is valid
    assert checker.contact_kind(checker.contact_ids(HOME)) is None
    planning = CollisionChecker(EnvConfig(scene="clutter.xml"), margin=0.005)
    planning.set_obstacles(np.array([[*tip[:2], top / 2, 0.05, 0.05, top / 2, 0.3], *far]))
    assert not planning.is_valid(HOME)   # 3 mm is inside the planner's 5 mm margin
    assert planning.contact_kind(planning.contact_ids(HOME)) == "obstacle"
    with pytest.raises(ValueError, match="3 obstacles"):
        checker.set_obstacles(np.zeros((2, 7)))
    pillar = CollisionChecker(EnvConfig(scene="pillar.xml"))
    with pytest.raises(ValueError, match="static boxes"):
        pillar.set_obstacles(pillar.obstacles.static + 0.1)


@pytest.mark.parametrize("margin, clearance_range", [(0.0, 0.0), (0.005, 0.05)])
def test_contact_ids_are_mujocos_contacts_closer_than_the_margin(margin, clearance_range):
    """On random poses among random boxes, ``contact_ids`` lists exactly the pairs of C
    MuJoCo's contact structs closer than the margin (all of them without a clearance range),
    and is empty exactly when ``is_valid`` holds."""
    cfg = EnvConfig(scene="clutter.xml")
    checker = CollisionChecker(cfg, margin=margin, clearance_range=clearance_range)
    rng = np.random.default_rng(3)
    scene = checker.obstacles
    drawn = obstacles.sample_boxes(jax.random.PRNGKey(3), cfg, len(scene.random_names))
    checker.set_obstacles(np.concatenate([scene.static.reshape(-1, 7), np.asarray(drawn)]))
    seen = 0
    for q in rng.uniform(-2.5, 2.5, (200, 6)):
        ids = checker.contact_ids(q)
        # The reference reads each MjContact struct on its own, not the arrays contact_ids reads.
        expected = [(int(c.geom1), int(c.geom2)) for c in checker.data.contact[:checker.data.ncon]
                    if clearance_range == margin or c.dist < margin]
        assert ids == expected
        assert (not ids) == checker.is_valid(q)
        seen += len(ids)
    assert seen > 50   # the poses do touch things


# --- failure causes ---------------------------------------------------------------------------
def _baseline(scene_file: str) -> OmplBaseline:
    return OmplBaseline(BaselineConfig(env=EnvConfig(scene=scene_file)))


def test_goal_inside_an_obstacle_is_a_collision_failure():
    baseline = _baseline("clutter.xml")
    target = np.array([-0.4, -0.25, 0.15])
    # Randomised box 0 put over the target: every tool-down IK goal collides with it.
    boxes = np.array([[-0.4, -0.25, 0.15, 0.06, 0.06, 0.15, 0.2],
                      [0.5, 0.4, 0.1, 0.05, 0.05, 0.1, 0.0],
                      [0.0, 0.6, 0.1, 0.05, 0.05, 0.1, 0.0]])
    row = baseline.run_episode(HOME, target, PlannerConfig(time_limit=0.2), boxes)
    assert row["failure"] == "collision" and row["failure_detail"] == "goal_in_collision"
    assert row["num_ik_in_bounds"] > 0 and row["num_goals"] == 0
    assert not row["success"] and row["plan_time"] is None
    # The same target with the box moved away is reached.
    boxes[0, :2] = (0.4, -0.4)
    row = baseline.run_episode(HOME, target, PlannerConfig(time_limit=1.0), boxes)
    assert row["success"], row["failure_detail"]


def test_no_plan_in_time_is_a_planning_timeout():
    baseline = _baseline("pillar.xml")
    target = np.array([0.45, 0.25, 0.1])   # beside the pillar: solved within 1 s
    for planner in ("RRTConnect", "BITstar"):
        row = baseline.run_episode(HOME, target, PlannerConfig(planner=planner,
                                                               time_limit=1e-6))
        assert row["failure"] == "planning_timeout" and not row["success"]
        assert row["num_goals"] > 0 and row["plan_time"] < 0.5
        assert row["query_time"] >= row["plan_time"] and baseline.last_path is None


def test_executed_motion_into_an_obstacle_is_a_collision_failure():
    """A planner blind to the pillar (free-space checker) plans through it: the dense re-check
    of the executed motion, which sees the pillar, ends the episode as a collision."""
    baseline = _baseline("pillar.xml")
    baseline.checker = CollisionChecker(EnvConfig())
    row = baseline.run_episode(HOME, np.array([0.65, 0.0, 0.1]), PlannerConfig(time_limit=1.0))
    assert row["failure"] == "collision" and row["failure_detail"] == "executed_obstacle"
    assert row["executed_collision"] and not row["success"] and not row["pose_success"]
    assert "obstacle_pillar" in row["executed_contact"]
    assert row["min_obstacle_clearance"] < 0 and row["collision_step"] >= 1


# --- the sweep --------------------------------------------------------------------------------
def test_sweep_on_an_obstacle_scene_faces_the_held_out_episodes(tmp_path, capsys):
    out = tmp_path / "sweep.json"
    assert ompl_sweep.main(["--scene", "clutter.xml", "--num-targets", str(NUM_TARGETS),
                            "--seed", str(SEED), "--planner", "RRTConnect", "BITstar",
                            "--time-limit", "0.5", "--workers", "1", "--no-progress",
                            "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["scene"] == "clutter.xml" and report["obstacles"] == 3
    assert report["version"] == 2 and report["config"]["planning_margin"] == 0.005
    reference = _scene("clutter.xml").episodes
    for run in report["runs"]:
        rows = [r for r in report["rows"] if r["planner"] == run["planner"]]
        np.testing.assert_array_equal([r["target"] for r in rows], reference["target"])
        np.testing.assert_array_equal([r["obstacles"] for r in rows], reference["obstacles"])
        assert set(run["failures"]) == {"no_ik", "collision", "planning_timeout",
                                        "execution_miss"}
        assert run["collision_rate"] == np.mean([r["executed_collision"] for r in rows])
        assert run["seconds_per_query"] == pytest.approx(np.mean([r["query_time"]
                                                                  for r in rows]))
        assert run["seconds_per_query"] > 0 and run["joint_path_length"]["median"] > 0
        assert 0 <= run["pose_success_rate"] <= run["success_rate"] <= 1
    assert report["collision_rate"] == report["runs"][0]["collision_rate"]
    assert "| BITstar | 0.5 |" in capsys.readouterr().out


def test_time_sweep_flag():
    parse = lambda *argv: ompl_sweep.config_from_args(  # noqa: E731
        ompl_sweep._parser().parse_args([*argv, "--json", "x.json"]))
    cfg = parse("--time-sweep", "--scene", "pillar.xml")
    assert cfg.planners == ("RRTConnect", "BITstar") and cfg.time_limits == (0.1, 1.0, 5.0)
    assert cfg.baseline.env.scene == "pillar.xml"
    cfg = parse("--time-sweep", "--planner", "rrtstar")
    assert cfg.planners == ("RRTstar",) and cfg.time_limits == (0.1, 1.0, 5.0)
    assert parse().planners == ("RRTConnect",) and parse().time_limits == (1.0,)
    with pytest.raises(ValueError, match="not found"):
        parse("--scene", "no_such_scene.xml")
