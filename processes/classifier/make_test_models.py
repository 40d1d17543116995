#!/usr/bin/env python3
"""Small ONNX models for the classifier's contract tests (tests/corpus/models/).

Each is a fixed, deterministic function of the input, so a test can compute the
expected output itself:
- mean_nhwc_rgb.onnx: input [N, 24, 32, 3] NHWC, 3 channels; output probabilities
  softmax([m, -m, 2m, 0]) where m is the mean of the input tensor, classes in the
  order bird, aircraft, drone, cloud (not the contract order).
- mean_nchw_gray_logits.onnx: input [N, 1, 16, 16]; output logits [m, 0, 0, -m]
  in contract order (aircraft, drone, bird, cloud); the metadata says logits.
- no_metadata.onnx: like mean_nchw_gray_logits without the skywatch.input entry.
- wrong_size.onnx: graph input [N, 1, 16, 16], metadata claims 71x71.
- nan_when_dark.onnx: input [N, 1, 16, 16]; output logits [ln(m - 0.5), 0, 0, 0]:
  NaN for a crop darker than mid-gray (m < 0.5), a class otherwise. Built with
  onnx.helper only (no torch needed).

    python3 make_test_models.py OUT_DIR            # all of them (torch + onnx)
    python3 make_test_models.py OUT_DIR --no-torch # only nan_when_dark.onnx
"""

import json
import os
import sys

if "--no-torch" not in sys.argv:
    import torch
    import torch.nn as nn
    Module = nn.Module
else:
    Module = object


class MeanModel(Module):
    def __init__(self, weights, softmax):
        super().__init__()
        self.register_buffer("w", torch.tensor(weights, dtype=torch.float32))
        self.softmax = softmax

    def forward(self, x):
        m = x.mean(dim=(1, 2, 3))[:, None]
        z = m * self.w[None, :]
        return torch.softmax(z, dim=1) if self.softmax else z


def export(model, shape, path, spec):
    import onnx

    torch.onnx.export(
        model,
        torch.zeros(*shape),
        path,
        opset_version=13,
        input_names=["image"],
        output_names=["out"],
        dynamic_axes={"image": {0: "n"}, "out": {0: "n"}},
    )
    m = onnx.load(path)
    if spec is not None:
        e = m.metadata_props.add()
        e.key = "skywatch.input"
        e.value = json.dumps(spec)
    onnx.save(m, path)


def nan_when_dark(path):
    import onnx
    from onnx import TensorProto, helper

    half = helper.make_tensor("half", TensorProto.FLOAT, [], [0.5])
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["m4"], axes=[2, 3], keepdims=1),
        helper.make_node("Flatten", ["m4"], ["m"], axis=1),
        helper.make_node("Sub", ["m", "half"], ["d"]),
        helper.make_node("Log", ["d"], ["l"]),
        helper.make_node("Sub", ["m", "m"], ["z"]),
        helper.make_node("Concat", ["l", "z", "z", "z"], ["out"], axis=1),
    ]
    graph = helper.make_graph(
        nodes,
        "nan_when_dark",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["n", 1, 16, 16])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, ["n", 4])],
        initializer=[half],
    )
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    m.ir_version = 8
    e = m.metadata_props.add()
    e.key = "skywatch.input"
    e.value = json.dumps({
        "width": 16, "height": 16, "channels": 1, "layout": "nchw",
        "mean": [0.0], "std": [1.0],
        "classes": ["aircraft", "drone", "bird", "cloud"],
        "output": "logits", "description": "test: NaN for a dark crop",
    })
    onnx.checker.check_model(m)
    onnx.save(m, path)


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    nan_when_dark(os.path.join(out, "nan_when_dark.onnx"))
    if "--no-torch" in sys.argv:
        return
    export(
        MeanModel([1.0, -1.0, 2.0, 0.0], True),
        (1, 24, 32, 3),
        os.path.join(out, "mean_nhwc_rgb.onnx"),
        {
            "width": 32, "height": 24, "channels": 3, "layout": "nhwc",
            "mean": [0.5, 0.25, 0.0], "std": [0.5, 0.25, 1.0],
            "classes": ["bird", "aircraft", "drone", "cloud"],
            "output": "probabilities", "description": "test: softmax of the input mean",
        },
    )
    gray = {
        "width": 16, "height": 16, "channels": 1, "layout": "nchw",
        "mean": [0.0], "std": [1.0],
        "classes": ["aircraft", "drone", "bird", "cloud"],
        "output": "logits", "description": "test: logits of the input mean",
    }
    export(MeanModel([1.0, 0.0, 0.0, -1.0], False), (1, 1, 16, 16), os.path.join(out, "mean_nchw_gray_logits.onnx"), gray)
    export(MeanModel([1.0, 0.0, 0.0, -1.0], False), (1, 1, 16, 16), os.path.join(out, "no_metadata.onnx"), None)
    export(MeanModel([1.0, 0.0, 0.0, -1.0], False), (1, 1, 16, 16), os.path.join(out, "wrong_size.onnx"), dict(gray, width=71, height=71))
    for f in sorted(os.listdir(out)):
        print(f, os.path.getsize(os.path.join(out, f)), "bytes")


if __name__ == "__main__":
    main()
