"""Evaluate a DDPG/TD3 checkpoint on held-out targets: ``python eval.py --help`` lists the flags."""

import sys

import mjx_ur5  # noqa: F401  (sets the CPU XLA flag before JAX starts)
from mjx_ur5.evaluation.main import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
