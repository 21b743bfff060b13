"""A trained policy outside JAX: export to plain arrays and ONNX, and load either with numpy.

  policy.py      ``Policy``: the exported actor, run with numpy (``policy.npz``) or
                 onnxruntime (``policy.onnx``); no JAX in its forward pass
  onnx_graph.py  the actor as an ONNX graph built with ``onnx.helper``
  export.py      checkpoint -> ``policy.npz``, ``policy.onnx``, ``policy.json``
"""

from mjx_ur5.deploy.policy import Policy, PolicyError

__all__ = ["Policy", "PolicyError"]
