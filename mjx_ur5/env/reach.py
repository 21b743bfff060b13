"""The UR5 reach environment of Liu et al. (2021) on MuJoCo MJX, with Brax's interface.

One environment is pure functions of (model, data); batches come from ``jax.vmap`` (see
``wrappers.py``). Observation (17 values, section 2.2), in this order:

  [0:4]   actuated joint angles q (shoulder pan, shoulder lift, elbow, wrist 1), rad
  [4:7]   elbow joint position (site ``elbow``), m
  [7:10]  wrist-2 joint position (site ``wrist_2``), m
  [10:13] goal - elbow, m
  [13:16] goal - wrist 2, m
  [16]    |goal - end effector| (d_c), m

Reward r = r_d + r_o + r_a + r_k (eqs. 1-5), each term in ``state.metrics``.

Obstacle scenes (geoms named ``obstacle*``; docs/task.md, "Obstacle scenes") add to this:
the observation goes on with 8 values per obstacle (``obstacles.observe``: centre, half
sizes, cos and sin of yaw), with ``EnvConfig.observe_clearance`` the clearance of each arm
capsule to each obstacle (``obstacles.observe_clearance``), and with
``EnvConfig.observe_goal_pose`` the goal's IK pose minus the actuated angles (and in any
scene, with ``EnvConfig.observe_servo``, the servo targets minus the actuated angles and
the actuated joints' velocities);
``info['obstacles']`` holds the episode's boxes (K, 7), the arm's clearance to them and to
the table is checked after every physics substep, a collision (clearance below
``collision_margin``) ends the episode as a failure with a fifth reward term r_c
(``collision_reward``), and every reset draws its target (and a randomised scene its boxes)
until the start pose is clear and the target has a clear tool-down IK pose in range
(``info['target_valid']`` is 0 for the rare reset where no draw passed; ``info['goal_q']``
and ``info['goal_clearance']`` are that IK pose's actuated angles and its clearance).
Success follows ``EnvConfig.success_rule``: 'pose' needs arrival (d_c < r_ah) with the tool
within o_th of straight down at the same step, 'arrive' arrival alone; success terminates
the episode and earns r_a. ``state.metrics`` reports both ``arrived`` and ``pose_success``
whatever the rule. Joint angles stay inside the allowable ranges by construction: the servo
targets are kept in range and rate-limited, and after each control step an angle that the
servo carried past a bound is put back on it with its outward velocity removed (an ideal
hard stop). How often that stop acts is counted in ``metrics['limit_stops']``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from mjx_ur5 import kinematics
from mjx_ur5.env import obstacles, targets
from mjx_ur5.env.chain import ChainPhysics
from mjx_ur5.env.config import ARM_JOINTS, EnvConfig, scene_path
from mjx_ur5.env.success import DOWN, success_flags

OBS_SIZE = 17
OBS_SLICES = {
    "joint_angles": slice(0, 4),
    "elbow_position": slice(4, 7),
    "wrist_2_position": slice(7, 10),
    "elbow_to_goal": slice(10, 13),
    "wrist_2_to_goal": slice(13, 16),
    "goal_distance": slice(16, 17),
}
REWARD_TERMS = ("distance_reward", "orientation_reward", "arrive_reward", "smoothness_reward")
COLLISION_TERM = "collision_reward"   # r_c, obstacle scenes only
# Draws per reset in obstacle scenes: target candidates per layout, and layouts (randomised
# scenes); the first clear pair is used.
_TARGET_DRAWS = 4
_LAYOUT_DRAWS, _LAYOUT_TARGET_DRAWS = 2, 2


def load_model(cfg: EnvConfig) -> mujoco.MjModel:
    """The C MuJoCo model of the task as the environment simulates it.

    The physics timestep is ``control_dt / physics_substeps``; contacts are disabled:
    the reach task has no obstacles, the paper's reward has no collision term, and contact
    detection would dominate MJX's cost. (The scene keeps its collision geometry for the
    planning baseline and for evaluation, which check it with C MuJoCo.)
    """
    model = mujoco.MjModel.from_xml_path(str(scene_path(cfg)))
    model.opt.timestep = cfg.control_dt / cfg.physics_substeps
    # The model has no joint limits or equalities, so disabling the constraint pipeline
    # changes nothing but MJX's cost; joint damping (~1 N m s/rad against 0.1 kg m^2 of
    # armature) is integrated explicitly, stable by a factor of 100 at 2 ms, and the env step
    # compiles without the constraint solver.
    disable = mujoco.mjtDisableBit
    model.opt.disableflags |= disable.mjDSBL_CONTACT | disable.mjDSBL_CONSTRAINT | \
        disable.mjDSBL_EULERDAMP
    # MJX rejects geom pairs it cannot collide (cylinder-box) even with contacts disabled.
    model.geom_contype[:] = 0
    model.geom_conaffinity[:] = 0
    return model


class UR5Reach(Env):
    """Reach a random target with the UR5's end effector, pointing down (Brax ``Env``)."""

    def __init__(self, cfg: EnvConfig | None = None):
        self.cfg = cfg = cfg or EnvConfig()
        self.mj_model = load_model(cfg)
        # On this process's first device: MJX's own default, jax.devices()[0], belongs to
        # process 0 in a multi-process run (the same device in a single-process one).
        device = jax.local_devices()[0]
        self.mjx_model = mjx.put_model(self.mj_model, device=device)
        m = self.mj_model

        def joint_id(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

        def actuator_of(name):
            ids = [i for i in range(m.nu) if m.actuator_trnid[i, 0] == joint_id(name)]
            if not ids:
                raise ValueError(f"joint {name!r} has no actuator in {cfg.scene}")
            return ids[0]

        self.arm_qpos_index = np.array([m.jnt_qposadr[joint_id(n)] for n in ARM_JOINTS])
        self.actuated_qpos_index = np.array([m.jnt_qposadr[joint_id(n)]
                                             for n in cfg.actuated_joints])
        self._v_index = np.array([m.jnt_dofadr[joint_id(n)] for n in cfg.actuated_joints])
        self._held_q_index = np.array([m.jnt_qposadr[joint_id(n)] for n in cfg.held_joints],
                                      dtype=int)
        self._ctrl_index = np.array([actuator_of(n) for n in cfg.actuated_joints])
        self._held_ctrl_index = np.array([actuator_of(n) for n in cfg.held_joints], dtype=int)
        site = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
        self._elbow, self._wrist_2, self._ee = site("elbow"), site("wrist_2"), site("end_effector")
        self._task_site_ids = np.array([self._elbow, self._wrist_2, self._ee])
        self.dh_sites = dh_sites_match(m, self.arm_qpos_index, tuple(self._task_site_ids))
        self._low = jnp.asarray(cfg.allowable_low, dtype=jnp.float32)
        self._high = jnp.asarray(cfg.allowable_high, dtype=jnp.float32)
        self._held = jnp.asarray(cfg.held_positions, dtype=jnp.float32)
        self.max_joint_step = cfg.max_joint_speed * cfg.control_dt  # rad per control step
        self._data0 = mjx.make_data(self.mjx_model, device=device)
        # The physics substep: mjx.step, or the same model's step for its chain of hinges
        # (from_model refuses a model outside that case, with the reason).
        self.chain = ChainPhysics.from_model(m) if cfg.physics == "chain" else None
        self._init_obstacles()

    def _init_obstacles(self) -> None:
        cfg = self.cfg
        raw = mujoco.MjModel.from_xml_path(str(scene_path(cfg)))
        self.scene_obstacles = obstacles.SceneObstacles.from_model(raw)
        self.has_obstacles = self.scene_obstacles.any
        self._num_capsules = 0
        self._parts = _observation_parts(cfg)
        if not self.has_obstacles:
            return
        default = EnvConfig()
        if (cfg.actuated_joints, cfg.held_joints, cfg.held_positions) != \
                (default.actuated_joints, default.held_joints, default.held_positions):
            raise ValueError("obstacle scenes need the default actuated and held joints "
                             "(target checks use the 4-joint tool-down IK)")
        self.arm_geometry = obstacles.ArmGeometry.from_model(raw)
        self._num_capsules = len(self.arm_geometry.capsule_names)
        self._parts = _observation_parts(cfg, self.scene_obstacles.count, self._num_capsules)
        self._static_boxes = jnp.asarray(self.scene_obstacles.static, jnp.float32)
        self._num_random = len(self.scene_obstacles.random_names)
        self._table_top = self.scene_obstacles.table_top

    # --- Brax Env interface -------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return sum(size for _, size in self._parts)

    @property
    def action_size(self) -> int:
        return len(self.cfg.actuated_joints)

    @property
    def goal_pose_slice(self) -> slice:
        """Where the observation holds the goal's pose less the actuated angles: the part
        ``observe_goal_pose`` adds in an obstacle scene, before any servo values. Raises
        ValueError where the observation has no such part."""
        slices = _part_slices(self._parts)
        if "goal_pose" not in slices:
            raise ValueError("the observation holds the goal's pose only in an obstacle scene "
                             "with observe_goal_pose")
        return slices["goal_pose"]

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> State:
        """A fresh episode: start angles and target drawn from ``rng`` (a PRNGKey)."""
        k_start, k_target, k_next = jax.random.split(rng, 3)
        q = targets.sample_start(k_start, self.cfg)
        qpos = self._data0.qpos.at[self.actuated_qpos_index].set(q)
        qpos = qpos.at[self._held_q_index].set(self._held)
        data = self._data0.replace(qpos=qpos, ctrl=self._ctrl(self._data0.ctrl, q))
        data = self._kinematics(data)
        extra_info = {}
        if self.has_obstacles:
            target, boxes, valid, clear, goal_q, goal_clear = self._draw_clear_episode(
                k_target, data)
            mocap = data.mocap_pos
            if self._num_random:
                mocap = mocap.at[self.scene_obstacles.random_mocap].set(
                    boxes[-self._num_random:, :3])
            data = data.replace(mocap_pos=mocap.at[0].set(target))
            extra_info = {"obstacles": boxes, "target_valid": valid,
                          "goal_clearance": goal_clear}
        else:
            target = targets.sample_target(k_target, self.cfg, data.site_xpos[self._ee])
            data = data.replace(mocap_pos=data.mocap_pos.at[0].set(target))
            if self.cfg.action_mode == "residual":
                goal_q = self.tool_down_goal(target)[0]
        if self.cfg.action_mode == "residual" or self.has_obstacles:
            # The IK pose the residual actions offset (among obstacles, the one the checks
            # found clear, which the via planner also reads).
            extra_info["goal_q"] = goal_q[:len(self.cfg.actuated_joints)]
        distance = self._distance(data)
        zero = jnp.zeros(())
        metrics = {name: zero for name in REWARD_TERMS}
        metrics.update(distance=distance, orientation_error=self._orientation_error(data),
                       success=zero, arrived=zero, pose_success=zero, limit_stops=zero)
        if self.has_obstacles:
            metrics.update({COLLISION_TERM: zero, "collision": zero, "clearance": clear})
        info = {
            "rng": k_next,          # (2,) key of the next automatic reset
            "step": jnp.zeros((), jnp.int32),
            "joint_target": q,      # (n_actuated,) rate-limited servo targets
            "distance": distance,   # d_c of this state, the next step's d_p
            "truncation": zero,     # 1.0 when the episode ended on the time limit
            "terminated": zero,     # 1.0 when the episode ended by success or collision
            **extra_info,
        }
        return State(data, self._observe(data, info), zero, zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        """One control step of ``control_dt``: servo targets from ``action``, then physics."""
        if action.shape != (self.action_size,):
            raise ValueError(f"action must have shape ({self.action_size},) per environment, "
                             f"got {action.shape}; vmap the env for batches")
        return self.step_to(state, self.servo_target(state, action))

    def servo_target(self, state: State, action: jax.Array) -> jax.Array:
        """The servo targets (n,) that ``action`` sets in ``state``: its goal in the action
        mode, approached from the last targets by at most ``max_joint_step`` per joint. Each
        joint's target depends on its own action alone."""
        cfg = self.cfg
        action = jnp.clip(action, -1.0, 1.0)
        joint_target = state.info["joint_target"]
        if cfg.action_mode == "absolute":
            goal = cfg.absolute_goal(action)
        elif cfg.action_mode == "residual":
            goal = jnp.clip(state.info["goal_q"] + action * cfg.residual_range, self._low,
                            self._high)
        else:
            goal = jnp.clip(joint_target + action * self.max_joint_step, self._low, self._high)
        # Both ends lie in the (convex) allowable box, so the rate-limited target does too.
        return joint_target + jnp.clip(goal - joint_target, -self.max_joint_step,
                                       self.max_joint_step)

    def step_to(self, state: State, joint_target: jax.Array) -> State:
        """One control step towards the servo targets ``joint_target`` (n,), which must lie
        in the allowable box within ``max_joint_step`` of the last ones, as every
        ``servo_target`` does (the safety shield picks among such targets)."""
        cfg = self.cfg
        data = state.pipeline_state.replace(ctrl=self._ctrl(state.pipeline_state.ctrl,
                                                            joint_target))
        if self.has_obstacles:
            # The pose after every substep (the last one after the hard stop), checked in one
            # batched call: one set of kernels instead of one per substep.
            def substep(d, _):
                d = self.physics_step(d)
                return d, d.qpos

            data, poses = jax.lax.scan(substep, data, None, length=cfg.physics_substeps)
            data, stops = self._hard_stop(data)
            poses = poses.at[-1].set(data.qpos)
            clear = obstacles.least(jax.vmap(self.clearance, in_axes=(0, None))(
                poses, state.info["obstacles"]))
        else:
            data = jax.lax.fori_loop(0, cfg.physics_substeps, lambda _, d: self.physics_step(d),
                                     data)
            data, stops = self._hard_stop(data)
        data = self._kinematics(data)

        d_p = state.info["distance"]
        d_c = self._distance(data)
        orientation_error = self._orientation_error(data)
        terms = self.reward_terms(d_p, d_c, orientation_error)
        step = state.info["step"] + 1
        arrived, pose_success, success = self.success(d_c, orientation_error)
        extra = {}
        if self.has_obstacles:
            collision = (clear < cfg.collision_margin).astype(jnp.float32)
            # A step that collides fails, whatever else it reached.
            arrived, pose_success, success = (x * (1.0 - collision)
                                              for x in (arrived, pose_success, success))
            terms["arrive_reward"] = terms["arrive_reward"] * (1.0 - collision)
            terms[COLLISION_TERM] = self.collision_reward(collision, clear)
            extra = {"collision": collision, "clearance": clear}
            terminated = jnp.maximum(success, collision)
        else:
            terminated = success
        reward = sum(terms.values())
        truncated = (1.0 - terminated) * (step >= cfg.episode_length)
        metrics = dict(terms, distance=d_c, orientation_error=orientation_error,
                       success=success, arrived=arrived, pose_success=pose_success,
                       limit_stops=stops, **extra)
        info = dict(state.info, step=step, joint_target=joint_target, distance=d_c,
                    truncation=truncated, terminated=terminated)
        done = jnp.maximum(terminated, truncated)
        return state.replace(pipeline_state=data, obs=self._observe(data, info), reward=reward,
                             done=done, metrics=metrics, info=info)

    # --- success and reward, eqs. (1)-(5) -----------------------------------------------
    def success(self, d_c: jax.Array,
                orientation_error: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(arrived, pose_success, success) of a state, each 0.0 or 1.0.

        arrived: d_c < r_ah; pose_success: arrived and |o_e - o_d| < o_th (the tool pointing
        down within eq. 3's threshold); success: the one of the two ``success_rule`` names.
        """
        flags = success_flags(self.cfg, d_c, orientation_error)
        return tuple(jnp.asarray(x, jnp.float32) for x in flags)

    def reward_terms(self, d_p: jax.Array, d_c: jax.Array,
                     orientation_error: jax.Array) -> dict[str, jax.Array]:
        """The four reward terms of eq. (1) from the previous and current goal distance.

        r_d = d_p - d_c (eq. 2); r_o = r_op if |o_e - o_d| < o_th (eq. 3), minus
        k |o_e - o_d| (``orientation_penalty``, 0 in the paper); r_a = r_ap on success (eq. 4:
        |d_c| < r_ah, and with the 'pose' rule the tool within o_th of down as well);
        r_k = -r_j if |r_d| > r_th (eq. 5).
        """
        cfg = self.cfg
        r_d = d_p - d_c
        _, _, success = self.success(d_c, orientation_error)
        terms = {
            "distance_reward": r_d,
            "orientation_reward": jnp.where(orientation_error < cfg.orientation_threshold,
                                            cfg.orientation_reward, 0.0)
            - cfg.orientation_penalty * orientation_error,
            "arrive_reward": cfg.arrive_reward * success,
            "smoothness_reward": jnp.where(jnp.abs(r_d) > cfg.smoothness_threshold,
                                           -cfg.smoothness_penalty, 0.0),
        }
        # Strong float32 everywhere, so a state from reset() and one from step() share one
        # jit signature (a weak-typed leaf would retrace the step once).
        return {name: jnp.asarray(value, jnp.float32) for name, value in terms.items()}

    def collision_reward(self, collision: jax.Array, clear: jax.Array) -> jax.Array:
        """r_c of obstacle scenes: -r_c on a colliding step, and with ``clearance_penalty``
        k_c > 0 also -k_c (1 - c / c_d) on every step whose clearance c is below c_d."""
        cfg = self.cfg
        close = jnp.clip(1.0 - clear / cfg.clearance_distance, 0.0, 1.0)
        return jnp.asarray(-cfg.collision_penalty * collision - cfg.clearance_penalty * close,
                           jnp.float32)

    # --- obstacles ---------------------------------------------------------------------
    def clearance(self, qpos: jax.Array, boxes: jax.Array) -> jax.Array:
        """Least distance, m, from the arm at ``qpos`` (nq,) to ``boxes`` and the table
        (negative where they overlap)."""
        return obstacles.clearance(self.arm_geometry, qpos, boxes, self._table_top)

    def path_clearance(self, qpos: jax.Array, poses: jax.Array,
                       boxes: jax.Array) -> jax.Array:
        """The least ``clearance`` over ``poses`` (P, n) of the actuated joints, the other
        joints as in ``qpos`` (nq,): how close a joint-space path sampled at those poses
        comes to ``boxes`` and the table."""
        return obstacles.least(jax.vmap(lambda p: self.clearance(
            qpos.at[self.actuated_qpos_index].set(p), boxes))(poses))

    def _draw_clear_episode(self, key: jax.Array, data: mjx.Data):
        """(target, boxes, valid, start clearance, IK pose (6,), its clearance) of a reset in
        an obstacle scene.

        Draws layouts (randomised scenes) and targets; a pair passes when the start pose is
        clear of the layout and the target is far enough from the start and has a tool-down
        IK pose inside the allowable ranges that is clear too. The first passing pair is
        used; where none passes, the first draw, with ``valid`` 0.
        """
        cfg = self.cfg
        k_layout, k_points = jax.random.split(key)
        if self._num_random:
            layouts, per_layout = _LAYOUT_DRAWS, _LAYOUT_TARGET_DRAWS
            drawn = jax.vmap(lambda k: obstacles.sample_boxes(k, cfg, self._num_random))(
                jax.random.split(k_layout, layouts))
            static = jnp.broadcast_to(self._static_boxes, (layouts, *self._static_boxes.shape))
            boxes = jnp.concatenate([static, drawn], axis=1)
        else:
            layouts, per_layout = 1, _TARGET_DRAWS
            boxes = self._static_boxes[None]
        points = targets.sample_workspace_points(k_points, cfg, (layouts, per_layout))
        far = jnp.linalg.norm(points - data.site_xpos[self._ee], axis=-1) >= \
            cfg.min_start_distance
        goals, in_range = jax.vmap(self.tool_down_goal)(points.reshape(-1, 3))
        # Start poses (one per layout) and goal poses, checked in one batched call.
        poses = jnp.concatenate([
            jnp.broadcast_to(data.qpos, (layouts, data.qpos.shape[0])),
            jax.vmap(lambda q: self._data0.qpos.at[self.arm_qpos_index].set(q))(goals)])
        layout_of = jnp.concatenate([jnp.arange(layouts),
                                     jnp.repeat(jnp.arange(layouts), per_layout)])
        clear = jax.vmap(self.clearance)(poses, boxes[layout_of])
        start_clear, goal_clear = clear[:layouts], clear[layouts:].reshape(layouts, per_layout)
        reach = in_range.reshape(layouts, per_layout) & (goal_clear >= cfg.collision_margin)
        passed = (reach & far & (start_clear >= cfg.collision_margin)[:, None]).reshape(-1)
        pick = jnp.argmax(passed)
        layout = pick // per_layout
        return (points.reshape(-1, 3)[pick], boxes[layout], passed.any().astype(jnp.float32),
                start_clear[layout], goals[pick], goal_clear.reshape(-1)[pick])

    def tool_down_goal(self, point: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(q (6,), ok): a tool-down IK pose of the end effector at ``point`` whose actuated
        angles have 2 pi equivalents inside the allowable ranges (ok False if none)."""
        branches, reachable = kinematics.reach_down_branches(point, jnp)
        low, high = self._low, self._high
        q4 = branches[:, :4]
        shifted = q4 + 2 * jnp.pi * jnp.ceil((low - q4) / (2 * jnp.pi))
        in_range = reachable & (shifted <= high).all(axis=1)
        best = jnp.argmax(in_range)
        q = branches[best].at[:4].set(shifted[best])
        return q, in_range.any()

    # --- helpers in MJX's (model, data) form --------------------------------------------
    def joint_angles(self, data: mjx.Data) -> jax.Array:
        """Angles (n_actuated,) of the actuated joints."""
        return data.qpos[self.actuated_qpos_index]

    def end_effector(self, data: mjx.Data) -> jax.Array:
        """Position (3,) of the suction tip."""
        return data.site_xpos[self._ee]

    def target(self, data: mjx.Data) -> jax.Array:
        """Position (3,) of the target disc."""
        return data.mocap_pos[0]

    def _ctrl(self, ctrl: jax.Array, joint_target: jax.Array) -> jax.Array:
        return ctrl.at[self._ctrl_index].set(joint_target).at[self._held_ctrl_index].set(
            self._held)

    def _kinematics(self, data: mjx.Data) -> mjx.Data:
        """The task's site poses for ``data.qpos``: by UR's DH chain where it matches the scene
        (``dh_sites``), else by ``mjx.kinematics``.

        With the DH chain only the elbow, wrist-2 and end-effector sites are brought up to
        date; the other derived fields of ``data`` (body poses, other sites) stay those of the
        last physics substep (of ``mjx.make_data`` after a reset), which every ``mjx.step``
        recomputes before it uses them. Call ``mjx.kinematics`` for a fully consistent Data.
        The DH chain computes only the three sites the task reads; ``mjx.kinematics`` computes
        every body.
        """
        if not self.dh_sites:
            return mjx.kinematics(self.mjx_model, data)
        elbow, wrist_2, ee, ee_rot = kinematics.task_sites(data.qpos[self.arm_qpos_index],
                                                           jnp)
        site_xpos = data.site_xpos.at[self._task_site_ids].set(jnp.stack([elbow, wrist_2, ee]))
        site_xmat = data.site_xmat.at[self._ee].set(ee_rot)
        return data.replace(site_xpos=site_xpos, site_xmat=site_xmat)

    def _distance(self, data: mjx.Data) -> jax.Array:
        return jnp.linalg.norm(self.target(data) - self.end_effector(data))

    def _orientation_error(self, data: mjx.Data) -> jax.Array:
        """|o_e - o_d|: norm of the tool axis minus straight down (0 down, 2 up)."""
        tool_axis = data.site_xmat[self._ee].reshape(3, 3)[:, 2]
        return jnp.linalg.norm(tool_axis - DOWN)

    def physics_step(self, data: mjx.Data) -> mjx.Data:
        """One physics timestep of ``cfg.physics``'s code (``mjx.step`` for 'mjx').

        With 'chain' only qpos, qvel and time advance; the other derived fields (qacc,
        forces, body poses) keep their last values, as the task reads none of them (its
        sites come from ``_kinematics``)."""
        if self.chain is None:
            return mjx.step(self.mjx_model, data)
        qpos, qvel = self.chain.step(data.qpos, data.qvel, data.ctrl)
        return data.replace(qpos=qpos, qvel=qvel, time=data.time + self.chain.timestep)

    def _hard_stop(self, data: mjx.Data) -> tuple[mjx.Data, jax.Array]:
        q = data.qpos[self.actuated_qpos_index]
        v = data.qvel[self._v_index]
        below, above = q < self._low, q > self._high
        v = jnp.where((below & (v < 0)) | (above & (v > 0)), 0.0, v)
        q = jnp.clip(q, self._low, self._high)
        data = data.replace(qpos=data.qpos.at[self.actuated_qpos_index].set(q),
                            qvel=data.qvel.at[self._v_index].set(v))
        return data, (below | above).sum().astype(jnp.float32)

    def _observe(self, data: mjx.Data, info: dict) -> jax.Array:
        # Each part by name, joined in the order of ``_observation_parts``, the list that
        # also gives the observation's size and layout.
        part = {
            "paper": lambda: self._obs(data),
            "obstacles": lambda: obstacles.observe(info["obstacles"]),
            "clearance": lambda: obstacles.observe_clearance(
                self.arm_geometry, data.qpos, info["obstacles"], self.cfg.clearance_cap),
            "goal_pose": lambda: info["goal_q"] - self.joint_angles(data),
            "servo_target_minus_angles": lambda: info["joint_target"] - self.joint_angles(data),
            "joint_velocities": lambda: data.qvel[self._v_index],
        }
        return jnp.concatenate([part[name]() for name, _ in self._parts])

    def _obs(self, data: mjx.Data) -> jax.Array:
        goal = self.target(data)
        elbow = data.site_xpos[self._elbow]
        wrist_2 = data.site_xpos[self._wrist_2]
        return jnp.concatenate([
            self.joint_angles(data), elbow, wrist_2, goal - elbow, goal - wrist_2,
            self._distance(data)[None],
        ])


def dh_sites_match(model: mujoco.MjModel, arm_qpos_index: np.ndarray,
                   site_ids: tuple[int, int, int], samples: int = 32, tol: float = 1e-9) -> bool:
    """Whether ``kinematics.task_sites`` reproduces the scene's elbow, wrist-2 and
    end-effector sites (C MuJoCo's ``mj_kinematics``) at ``samples`` random arm poses and
    the model's own pose, to ``tol`` metres (and ``tol`` in the end-effector rotation).

    True for ``scenes/ur5.xml`` (built on UR's DH frames); a scene with another arm or
    another base placement gets False, and the env then uses ``mjx.kinematics``.
    """
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    poses = [data.qpos[arm_qpos_index].copy()] + \
        [rng.uniform(-np.pi, np.pi, 6) for _ in range(samples)]
    elbow, wrist_2, ee = site_ids
    for q in poses:
        data.qpos[arm_qpos_index] = q
        mujoco.mj_kinematics(model, data)
        want = kinematics.task_sites(np.asarray(q, np.float64))
        got = (data.site_xpos[elbow], data.site_xpos[wrist_2], data.site_xpos[ee],
               data.site_xmat[ee].reshape(3, 3))
        if any(np.abs(w - g).max() > tol for w, g in zip(want, got)):
            return False
    return True


def _observation_parts(cfg: EnvConfig, num_obstacles: int = 0,
                       num_capsules: int = 0) -> list[tuple[str, int]]:
    """Name and length of each part of the observation, in order (``UR5Reach._observe``
    joins them by these names): the paper's 17; in an obstacle scene the obstacles, then with
    ``observe_clearance`` the clearances and with ``observe_goal_pose`` the goal's pose
    less the angles; last, with ``observe_servo``, the servo values."""
    n = len(cfg.actuated_joints)
    parts = [("paper", OBS_SIZE)]
    if num_obstacles:
        parts.append(("obstacles", obstacles.OBS_PER_OBSTACLE * num_obstacles))
        if cfg.observe_clearance:
            parts.append(("clearance", num_capsules * num_obstacles))
        if cfg.observe_goal_pose:
            parts.append(("goal_pose", n))
    if cfg.observe_servo:
        parts += [("servo_target_minus_angles", n), ("joint_velocities", n)]
    return parts


def _part_slices(parts: list[tuple[str, int]]) -> dict[str, slice]:
    """Each named part's place in the observation."""
    slices, start = {}, 0
    for name, size in parts:
        slices[name] = slice(start, start + size)
        start += size
    return slices


def observation_layout(cfg: EnvConfig) -> dict[str, list[int]]:
    """[start, stop) of each named part of a free-space env's observation: ``OBS_SLICES``,
    then with ``observe_servo`` the servo targets minus the actuated angles and the actuated
    velocities."""
    layout = {name: [s.start, s.stop] for name, s in OBS_SLICES.items()}
    layout.update({name: [s.start, s.stop] for name, s in
                   _part_slices(_observation_parts(cfg)).items() if name != "paper"})
    return layout


def scene_has_obstacles(cfg: EnvConfig, model: mujoco.MjModel | None = None) -> bool:
    """Whether the scene ``cfg`` builds has obstacles (geoms named ``obstacle*``); ``model``,
    where given, is that scene already loaded."""
    model = model or mujoco.MjModel.from_xml_path(str(scene_path(cfg)))
    return obstacles.SceneObstacles.from_model(model).any


def observation_size(cfg: EnvConfig, model: mujoco.MjModel | None = None) -> int:
    """Length of the observation of the env ``cfg`` builds: 17, plus 8 per obstacle, plus
    with ``observe_clearance`` one per arm capsule and obstacle, plus with
    ``observe_goal_pose`` one per actuated joint, plus with ``observe_servo`` two per
    actuated joint; ``model``, where given, is that scene already loaded."""
    model = model or mujoco.MjModel.from_xml_path(str(scene_path(cfg)))
    scene_obstacles = obstacles.SceneObstacles.from_model(model)
    capsules = len(obstacles.ArmGeometry.from_model(model).capsule_names) \
        if scene_obstacles.any else 0
    return sum(size for _, size in _observation_parts(cfg, scene_obstacles.count, capsules))


def make_env(cfg: EnvConfig | None = None, **overrides) -> UR5Reach:
    """The reach environment with ``EnvConfig`` defaults, or ``cfg``, updated by ``overrides``
    (behind the safety shield where ``shield_margin`` > 0).

    Unknown override names raise ValueError listing the valid ones.
    """
    cfg = cfg or EnvConfig()
    if overrides:
        valid = {f.name for f in __import__("dataclasses").fields(EnvConfig)}
        unknown = sorted(set(overrides) - valid)
        if unknown:
            raise ValueError(f"unknown env setting(s) {unknown}; valid: {sorted(valid)}")
        cfg = cfg.replace(**overrides)
    env = UR5Reach(cfg)
    if cfg.shield_margin > 0:
        from mjx_ur5.env.shield import Shield  # imported here: it wraps what this builds
        return Shield(env, margin=cfg.shield_margin, slide=cfg.shield_slide)
    return env
