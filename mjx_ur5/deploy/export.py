"""Export a checkpoint's policy: ``policy.npz``, ``policy.onnx`` and ``policy.json``.

The arrays come from the restored Flax actor (``Dense_0`` ... ``Dense_n``, kernel (in, out))
and the observation normaliser (``std = sqrt(var + 1e-8)`` in float32, as
``Normalizer.apply`` computes it); ``policy.json`` says what they mean.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import time
from pathlib import Path

import numpy as np

from mjx_ur5.deploy.onnx_graph import build_model
from mjx_ur5.deploy.policy import JSON_NAME, KIND, NPZ_NAME, ONNX_NAME, VERSION
from mjx_ur5.env.reach import observation_layout, observation_size, scene_has_obstacles
from mjx_ur5.evaluation.policy import CheckpointPolicy

OBS_CLIP = 10.0  # Normalizer.apply's clip
OBS_EPS = 1e-8   # Normalizer.apply's variance floor


def policy_arrays(policy: CheckpointPolicy) -> dict[str, np.ndarray]:
    """The actor's dense layers and the normaliser of ``policy`` as float32 numpy arrays."""
    params = policy.actor_params["params"]
    layers = sorted((k for k in params if k.startswith("Dense_")),
                    key=lambda k: int(k.split("_")[1]))
    if len(layers) != len(policy.config.learner.actor_hidden) + 1:
        raise ValueError(f"the actor has layers {layers}, expected "
                         f"{len(policy.config.learner.actor_hidden) + 1} dense layers")
    arrays = {}
    for i, name in enumerate(layers):
        arrays[f"W{i}"] = np.asarray(params[name]["kernel"], np.float32)
        arrays[f"b{i}"] = np.asarray(params[name]["bias"], np.float32)
    norm = policy.normalizer
    var = np.asarray(norm.var, np.float32)
    arrays.update(obs_mean=np.asarray(norm.mean, np.float32),
                  obs_std=np.sqrt(var + np.float32(OBS_EPS)).astype(np.float32),
                  obs_clip=np.float32(OBS_CLIP), normalize=np.bool_(norm.enabled))
    return arrays


def describe(policy: CheckpointPolicy) -> dict:
    """``policy.json``: what the arrays mean and the configuration they came with."""
    env = policy.config.env
    n = len(env.actuated_joints)
    mode = env.action_mode
    mapping = (
        "joint goal = low + (a + 1) / 2 * (high - low)" if mode == "absolute"
        else "joint goal = clip(previous target + a * max_joint_speed * control_dt, low, high)")
    return {
        "kind": KIND,
        "version": VERSION,
        "files": {"arrays": NPZ_NAME, "onnx": ONNX_NAME},
        "source": {"checkpoint": str(policy.path), "run_dir": str(policy.run_dir),
                   "step": policy.step, "algo": policy.algo},
        "exported": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "observation": {
            "size": observation_size(env), "dtype": "float32",
            "layout": observation_layout(env),
            "units": "rad for joint angles and servo targets, rad/s for joint velocities, m "
                     "for positions and distances, in the world frame (base at the origin, z "
                     "up)",
            "normaliser": "inside the policy: (obs - obs_mean) / obs_std clipped to "
                          "+-obs_clip; feed raw observations",
        },
        "action": {
            "size": n, "dtype": "float32", "range": [-1.0, 1.0],
            "joints": list(env.actuated_joints), "mode": mode, "mapping": mapping,
            "allowable_low": list(env.allowable_low),
            "allowable_high": list(env.allowable_high),
            "rate_limit": env.max_joint_speed,
            "rate_limit_note": "the servo target moves at most rate_limit * control_dt rad "
                               "per control step towards the goal",
            "held_joints": list(env.held_joints),
            "held_positions": list(env.held_positions),
        },
        "control_dt": env.control_dt,
        "episode_length": env.episode_length,
        "network": {"hidden": list(policy.config.learner.actor_hidden),
                    "activation": "relu", "output": "tanh"},
        "env": dataclasses.asdict(env),
        "run_config": policy.config.to_json(),
    }


def export(policy: CheckpointPolicy, out: str | Path,
           seconds: float | None = None) -> dict[str, Path]:
    """Write the three files of ``policy`` into ``out``; returns their paths by kind.

    ``seconds``, the time taken to restore the checkpoint, is recorded in ``policy.json``
    (``export_seconds``, with the time taken here added).
    """
    t0 = time.perf_counter()
    if scene_has_obstacles(policy.config.env):
        raise ValueError(f"{policy.path} was trained on the obstacle scene "
                         f"{policy.config.env.scene!r}; export covers the free-space task only")
    if policy.config.env.action_mode == "residual":
        raise ValueError(f"{policy.path} acts in the 'residual' mode, whose actions offset an "
                         "IK pose the exported files do not compute; export covers the "
                         "'absolute' and 'delta' modes")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = policy_arrays(policy)
    paths = {"arrays": out / NPZ_NAME, "onnx": out / ONNX_NAME, "json": out / JSON_NAME}
    np.savez(paths["arrays"], **arrays)
    model = build_model(arrays, doc=f"mjx_ur5 {policy.algo} actor of {policy.path}")
    paths["onnx"].write_bytes(model.SerializeToString())
    meta = describe(policy)
    meta["export_seconds"] = (seconds or 0.0) + time.perf_counter() - t0
    paths["json"].write_text(json.dumps(meta, indent=1) + "\n")
    return paths
