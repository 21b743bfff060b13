"""The exported actor as an ONNX graph, built node by node with ``onnx.helper``.

observation (batch, 17) float32 -> Sub(mean) -> Div(std) -> Clip(-c, c) -> [MatMul, Add,
Relu] x hidden -> MatMul, Add, Tanh -> action (batch, n) float32. The normaliser is part of the
graph, so a caller feeds raw observations. Opset 17 and IR version 8 are old enough for every
maintained ONNX runtime (onnxruntime 1.13 and later, TensorRT 8.6, OpenVINO 2023).
"""

from __future__ import annotations

import numpy as np

from mjx_ur5.deploy.policy import ONNX_INPUT, ONNX_OUTPUT, num_layers

OPSET = 17
IR_VERSION = 8


def build_model(arrays: dict[str, np.ndarray], doc: str = ""):
    """An ``onnx.ModelProto`` computing ``deploy.policy.forward`` on ``arrays``."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    obs_size = int(arrays["W0"].shape[0])
    layers = num_layers(arrays)
    action_size = int(arrays[f"b{layers - 1}"].shape[0])
    inits, nodes = [], []

    def const(name, value):
        inits.append(numpy_helper.from_array(np.asarray(value, np.float32), name))
        return name

    x = ONNX_INPUT
    if bool(arrays["normalize"]):
        clip = float(arrays["obs_clip"])
        nodes += [
            helper.make_node("Sub", [x, const("obs_mean", arrays["obs_mean"])], ["centred"]),
            helper.make_node("Div", ["centred", const("obs_std", arrays["obs_std"])],
                             ["scaled"]),
            helper.make_node("Clip", ["scaled", const("clip_low", -clip),
                                      const("clip_high", clip)], ["normalised"]),
        ]
        x = "normalised"
    for i in range(layers):
        last = i == layers - 1
        nodes += [
            helper.make_node("MatMul", [x, const(f"W{i}", arrays[f"W{i}"])], [f"mm{i}"]),
            helper.make_node("Add", [f"mm{i}", const(f"b{i}", arrays[f"b{i}"])], [f"pre{i}"]),
            helper.make_node("Tanh" if last else "Relu", [f"pre{i}"],
                             [ONNX_OUTPUT if last else f"h{i}"]),
        ]
        x = f"h{i}"
    graph = helper.make_graph(
        nodes, "mjx_ur5_actor",
        [helper.make_tensor_value_info(ONNX_INPUT, TensorProto.FLOAT, ["batch", obs_size])],
        [helper.make_tensor_value_info(ONNX_OUTPUT, TensorProto.FLOAT, ["batch", action_size])],
        initializer=inits)
    model = helper.make_model(graph, producer_name="mjx_ur5", doc_string=doc,
                              opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model, full_check=True)
    return model
