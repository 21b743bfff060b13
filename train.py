"""Train DDPG or TD3 on the MJX UR5 reach task: ``python train.py --help`` lists every flag."""

import sys

import mjx_ur5  # noqa: F401  (sets the CPU XLA flag before JAX starts)
from mjx_ur5.training.main import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
