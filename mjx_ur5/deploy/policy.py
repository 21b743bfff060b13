"""The exported policy, run with numpy alone (or onnxruntime for the ONNX file).

An export directory holds ``policy.npz`` (the actor's dense layers ``W0, b0, ..., Wn, bn`` and
the observation normaliser ``obs_mean``, ``obs_std``, ``obs_clip``, ``normalize``),
``policy.onnx`` (the same computation as one graph) and ``policy.json`` (what the arrays mean:
observation layout, action mapping, control period, the env configuration and the checkpoint).

The forward pass is the training actor's: ``x = clip((obs - mean) / std, -clip, clip)``, then
ReLU dense layers, then a tanh dense layer, so actions lie in [-1, 1].
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

NPZ_NAME = "policy.npz"
ONNX_NAME = "policy.onnx"
JSON_NAME = "policy.json"
ONNX_INPUT = "observation"
ONNX_OUTPUT = "action"
KIND = "mjx_ur5_policy"
VERSION = 1


class PolicyError(ValueError):
    """An export directory or file that cannot be loaded."""


def forward(arrays: dict[str, np.ndarray], obs: np.ndarray) -> np.ndarray:
    """The actor on raw observations ``obs`` (..., 17; 25 with observe_servo) -> actions
    (..., n) in float32."""
    x = np.asarray(obs, np.float32)
    if bool(arrays["normalize"]):
        clip = np.float32(arrays["obs_clip"])
        x = np.clip((x - arrays["obs_mean"]) / arrays["obs_std"], -clip, clip)
    layers = num_layers(arrays)
    for i in range(layers):
        x = x @ arrays[f"W{i}"] + arrays[f"b{i}"]
        x = np.maximum(x, 0.0) if i < layers - 1 else np.tanh(x)
    return x.astype(np.float32, copy=False)


def num_layers(arrays: dict[str, np.ndarray]) -> int:
    """Dense layers in ``arrays`` (hidden ones plus the output layer)."""
    n = 0
    while f"W{n}" in arrays:
        n += 1
    return n


class Policy:
    """An exported policy: ``policy(obs)`` maps raw observations (17,) or (B, 17) (25 with
    observe_servo) to actions (n,) or (B, n) in [-1, 1], float32.

    ``Policy.load(path)`` takes an export directory (``backend='numpy'`` reads ``policy.npz``,
    ``'onnx'`` runs ``policy.onnx`` in onnxruntime) or one of the two files. ``meta`` is
    ``policy.json`` when it is there (the env configuration, action mapping, source).
    """

    def __init__(self, arrays: dict[str, np.ndarray] | None = None, session=None,
                 meta: dict | None = None):
        if (arrays is None) == (session is None):
            raise ValueError("give exactly one of arrays and an onnxruntime session")
        self.arrays = arrays
        self.session = session
        self.meta = meta or {}
        self.backend = "numpy" if arrays is not None else "onnx"

    @classmethod
    def load(cls, path: str | Path, backend: str = "numpy") -> Policy:
        path = Path(path)
        if path.is_dir():
            if backend not in ("numpy", "onnx"):
                raise PolicyError(f"backend must be 'numpy' or 'onnx', got {backend!r}")
            folder, file = path, path / (NPZ_NAME if backend == "numpy" else ONNX_NAME)
        else:
            folder, file = path.parent, path
        if not file.is_file():
            raise PolicyError(f"no exported policy at {file} (write one with "
                              f"python -m mjx_ur5.export)")
        meta = read_meta(folder) if (folder / JSON_NAME).is_file() else None
        if file.suffix == ".npz":
            with np.load(file) as blob:
                arrays = {k: blob[k] for k in blob.files}
            for key in ("W0", "b0", "obs_mean", "obs_std", "obs_clip", "normalize"):
                if key not in arrays:
                    raise PolicyError(f"{file} lacks the array {key!r}: not an mjx_ur5 export")
            return cls(arrays=arrays, meta=meta)
        if file.suffix == ".onnx":
            import onnxruntime

            options = onnxruntime.SessionOptions()
            # One thread: a control loop calls it on one observation at a time.
            options.intra_op_num_threads = 1
            options.inter_op_num_threads = 1
            session = onnxruntime.InferenceSession(str(file), options,
                                                   providers=["CPUExecutionProvider"])
            return cls(session=session, meta=meta)
        raise PolicyError(f"{file}: expected a {NPZ_NAME} or {ONNX_NAME} file")

    @property
    def action_size(self) -> int:
        if self.arrays is not None:
            return int(self.arrays[f"b{num_layers(self.arrays) - 1}"].shape[0])
        return int(self.session.get_outputs()[0].shape[1])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if self.arrays is not None:
            out = forward(self.arrays, batch)
        else:
            out = self.session.run([ONNX_OUTPUT], {ONNX_INPUT: np.ascontiguousarray(batch)})[0]
        return out[0] if single else out


def read_meta(folder: str | Path) -> dict:
    """``policy.json`` of an export directory; PolicyError if it is missing or foreign."""
    path = Path(folder) / JSON_NAME
    try:
        meta = json.loads(path.read_text())
    except OSError as err:
        raise PolicyError(f"cannot read {path}: {err.strerror or err}") from None
    except json.JSONDecodeError as err:
        raise PolicyError(f"{path} is not JSON: {err}") from None
    if not isinstance(meta, dict) or meta.get("kind") != KIND:
        raise PolicyError(f"{path} is not an mjx_ur5 policy description (kind {KIND!r})")
    return meta
