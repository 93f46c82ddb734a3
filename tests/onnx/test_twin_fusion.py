"""The twin's fused GroupNorm and SiLU (gaussedit_onnx.fusion): found in exported graphs, same values and
gradients as the node-by-node evaluation and onnxruntime, and left alone when the pattern is not exact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from torch import nn

from gaussedit_onnx.export import export_module
from gaussedit_onnx.fusion import _group_norm
from gaussedit_onnx.ops import OPS, OnnxNode, OpContext
from gaussedit_onnx.twin import OnnxTwin
from gaussedit_onnx.twin_check import check_twin


class Block(nn.Module):
    """A diffusers-style resnet piece: GroupNorm -> SiLU -> conv, and a GroupNorm without affine."""

    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.norm = nn.GroupNorm(4, 8, eps=1e-6)
        self.conv = nn.Conv2d(8, 8, 3, padding=1)
        self.plain = nn.GroupNorm(2, 8, affine=False)
        with torch.no_grad():
            self.norm.weight.normal_()
            self.norm.bias.normal_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.plain(self.conv(nn.functional.silu(self.norm(x))))


@pytest.fixture(scope="module")
def block_graph(tmp_path_factory: pytest.TempPathFactory) -> tuple[nn.Module, Path]:
    module = Block().eval()
    path = tmp_path_factory.mktemp("fusion") / "block.onnx"
    export_module(module, [torch.randn(1, 8, 6, 6)], path, input_names=["x"], output_names=["y"],
                  dynamic_axes={"x": {0: "b", 2: "h", 3: "w"}})  # fmt: skip
    return module, path


def test_patterns_are_fused_and_agree_with_the_module_and_onnxruntime(block_graph) -> None:
    module, path = block_graph
    model = onnx.load(str(path))
    fused, plain = OnnxTwin(model), OnnxTwin(model, fuse=False)
    assert fused.fused == {"gaussedit.GroupNorm": 2, "gaussedit.SiLU": 1}
    assert plain.fused == {} and len(fused.nodes) < len(plain.nodes)
    x = torch.randn(2, 8, 5, 7, generator=torch.Generator().manual_seed(1))
    assert check_twin(fused, path, {"x": x.numpy()}, rtol=1e-5) < 1e-5
    grads = []
    for twin in (fused, plain):
        xi = x.clone().requires_grad_(True)
        (twin(xi)[0] * torch.linspace(-1, 1, 7)).sum().backward()
        grads.append(xi.grad)
    xm = x.clone().requires_grad_(True)
    (module(xm) * torch.linspace(-1, 1, 7)).sum().backward()
    torch.testing.assert_close(grads[0], xm.grad, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-5, atol=1e-6)


def test_an_overridden_converter_or_a_visible_intermediate_blocks_the_fusion(block_graph) -> None:
    _, path = block_graph
    model = onnx.load(str(path))
    twin = OnnxTwin(model, ops={**OPS, "Sigmoid": lambda n, a, c: [torch.sigmoid(a[0])]})
    assert "gaussedit.SiLU" not in twin.fused and twin.fused["gaussedit.GroupNorm"] == 2
    sigmoid = next(n for n in model.graph.node if n.op_type == "Sigmoid")
    model.graph.output.append(onnx.ValueInfoProto(name=sigmoid.output[0]))
    assert "gaussedit.SiLU" not in OnnxTwin(model).fused


def test_fused_group_norm_falls_back_when_the_shapes_are_not_per_channel() -> None:
    node = OnnxNode(0, "g", "gaussedit.GroupNorm", "", ("x", "g", "b"), ("y",), {"groups": 3, "epsilon": 1e-5})
    x = torch.randn(2, 4, 3, 3)  # 4 channels, 3 groups: not a group norm torch accepts
    gamma, beta = torch.randn(4, 1, 1), torch.randn(4, 1, 1)
    (y,) = _group_norm(node, [x, gamma, beta], OpContext(17))
    expected = nn.functional.instance_norm(x.reshape(2, 3, -1), eps=1e-5).reshape(x.shape) * gamma + beta
    assert torch.equal(y, expected)
    assert np.isfinite(y.numpy()).all()
