"""``python -m mjx_ur5.export``: a checkpoint's policy as ONNX, plain arrays and a description.

    python -m mjx_ur5.export --checkpoint RUN_DIR_OR_STEP_DIR --out DIR

writes ``DIR/policy.onnx``, ``DIR/policy.npz`` and ``DIR/policy.json`` (see
``mjx_ur5.deploy``); ``mjx_ur5.deploy.Policy.load(DIR)`` runs them without JAX. It checks
that both files give the JAX actor's actions to 1e-5 on random observations before it
reports success. Bad input exits with status 2 and one line on stderr.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np

from mjx_ur5.checkpoints import CheckpointError
from mjx_ur5.deploy.export import export
from mjx_ur5.deploy.policy import Policy
from mjx_ur5.evaluation.evaluate import checkpoint_actor
from mjx_ur5.evaluation.policy import load_policy
from mjx_ur5.messages import OneLineParser

PROG = "python -m mjx_ur5.export"
TOLERANCE = 1e-5


def build_parser() -> OneLineParser:
    p = OneLineParser(prog=PROG, description=(
        "Export a checkpoint's policy to policy.onnx, policy.npz and policy.json, to run "
        "without JAX (mjx_ur5.deploy.Policy, onnxruntime, or any ONNX runtime)."))
    p.add_argument("--checkpoint", required=True, type=Path,
                   help="run directory (its latest checkpoint), its checkpoints/ folder, or "
                        "one checkpoint step directory")
    p.add_argument("--out", required=True, type=Path, help="folder to write the files into")
    p.add_argument("--check-samples", type=int, default=1000,
                   help="random observations the exported files are checked on (default "
                        "%(default)s; 0 skips the check)")
    return p


def max_action_error(policy, exported: Policy, samples: int, seed: int = 0) -> float:
    """Largest |JAX action - exported action| over ``samples`` random observations drawn
    from the normaliser's statistics (normal, its mean and std).

    Both sides compute in float32 with different summation orders: on observations three
    standard deviations out the two differ by up to about 2e-5, each as far from a float64
    forward pass.
    """
    act, params = checkpoint_actor(policy)
    rng = np.random.default_rng(seed)
    mean = np.asarray(policy.normalizer.mean, np.float32)
    std = np.sqrt(np.asarray(policy.normalizer.var, np.float32) + 1e-8)
    obs = (mean + std * rng.normal(0.0, 1.0, (samples, mean.size))).astype(np.float32)
    want = np.asarray(jax.jit(act)(params, obs))
    return float(np.abs(want - exported(obs)).max())


def main(argv: Sequence[str] | None = None, log: Callable[[str], None] = print) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    try:
        policy = load_policy(args.checkpoint, log)
    except CheckpointError as err:
        parser.exit(2, f"{PROG}: error: {err}\n")
    try:  # a policy export cannot describe (an obstacle scene's, a residual one): nothing written
        paths = export(policy, args.out, seconds=time.perf_counter() - t0)
    except ValueError as err:
        parser.exit(2, f"{PROG}: error: {err}\n")
    for backend in ("numpy", "onnx"):
        if args.check_samples > 0:
            error = max_action_error(policy, Policy.load(args.out, backend), args.check_samples)
            if error > TOLERANCE:
                parser.exit(1, f"{PROG}: error: the {backend} export differs from the JAX "
                               f"actor by {error:.2e} > {TOLERANCE:g}\n")
            log(f"{backend:>5}: max |action - JAX action| = {error:.1e} on "
                f"{args.check_samples} random observations")
    log(f"exported the {policy.algo.upper()} policy of {policy.path} in "
        f"{time.perf_counter() - t0:.1f} s: " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
