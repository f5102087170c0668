"""ONNX export: parity with torch in onnxruntime, the TensorRT 10.3 operator check, decomposed attention."""

from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
torch = pytest.importorskip("torch")

from onnx import TensorProto, helper  # noqa: E402

from omnibench.deploy.onnx_export import (FP16_TOLERANCE, convert_to_fp16, decomposed_attention,  # noqa: E402
                                          example_inputs, export_onnx, math_attention, parity_check)
from omnibench.deploy.trt_ops import TRT_SUPPORTED_OPS, check_tensorrt_compat  # noqa: E402
from omnibench.errors import InputError  # noqa: E402

S, H = 4, 32  # S = 4 views of 64 x 32 ERP: small, but the 1/32 grid still has windows and padding


def _randomized(seed: int, variant: str = "aha"):
    """tiny with its random init perturbed, so the depth output varies over the image (a freshly
    initialised head predicts nearly the constant init depth, which would make parity trivial)."""
    from omnibench.model import build_model

    torch.manual_seed(seed)
    model = build_model("tiny", variant).eval()
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.03)
    return model


@pytest.fixture(scope="module")
def tiny_export(tmp_path_factory):
    model = _randomized(0)
    path = tmp_path_factory.mktemp("export") / "tiny.onnx"
    return model, export_onnx(model, path, frames=S, height=H)


def test_tiny_export_matches_torch_in_onnxruntime(tiny_export):
    model, res = tiny_export
    assert res.parity is not None and res.parity.ok
    assert res.parity.max_abs["depth"] < 1e-4 and res.parity.max_abs["confidence"] < 1e-3
    # an independent run on fresh inputs (other seed), not the ones the export was checked with
    images, mask = example_inputs(S, H, seed=7)
    with torch.no_grad():
        depth = model(images, mask)["depth"]
    spread = float(depth.max() - depth.min())
    assert spread > 0.05  # the output varies, so agreement to 1e-4 means something
    rep = parity_check(res.onnx_path, model, images, mask, atol=1e-4, rtol=1e-3)
    assert rep.ok, rep.summary()
    assert rep.max_abs["depth"] < 1e-3 * spread


def test_tiny_export_graph_is_static_decomposed_and_trt_compatible(tiny_export):
    _, res = tiny_export
    proto = onnx.load(str(res.onnx_path))
    assert 17 <= res.opset <= 20
    ops = {n.op_type for n in proto.graph.node}
    assert "MatMul" in ops and "Softmax" in ops and "LayerNormalization" in ops
    assert "Attention" not in ops and not any(n.domain not in ("", "ai.onnx") for n in proto.graph.node)
    assert ops <= TRT_SUPPORTED_OPS
    for vi in list(proto.graph.input) + list(proto.graph.output):
        dims = [d.dim_value for d in vi.type.tensor_type.shape.dim]
        assert all(d > 0 for d in dims), f"{vi.name} has a dynamic dimension"
    shapes = {vi.name: [d.dim_value for d in vi.type.tensor_type.shape.dim] for vi in proto.graph.input}
    assert shapes["images"] == [1, S, 3, H, 2 * H]
    assert res.trt.ok, res.trt.summary()
    assert check_tensorrt_compat(res.onnx_path).ok
    text = res.commands_path.read_text()
    assert "--onnx=tiny.onnx" in text and "--fp16" in text and "--exportTimes=tiny.times.json" in text
    assert "--saveEngine=tiny.fp16.engine" in text


def test_fp16_graph_within_half_precision_tolerance(tiny_export, tmp_path):
    # the --fp16 path of export_onnx: the fp32 graph converted, then checked against torch fp32
    model, res = tiny_export
    proto = convert_to_fp16(res.onnx_path, tmp_path / "tiny16.onnx")
    assert any(t.data_type == TensorProto.FLOAT16 for t in proto.graph.initializer)
    assert proto.graph.input[0].type.tensor_type.elem_type == TensorProto.FLOAT  # float32 I/O kept
    images, mask = example_inputs(S, H, seed=3)
    atol, rtol = FP16_TOLERANCE
    rep = parity_check(tmp_path / "tiny16.onnx", model, images, mask, atol=atol, rtol=rtol)
    assert rep.ok, rep.summary()
    assert rep.max_abs["depth"] > 1e-6  # really computed in half precision
    assert check_tensorrt_compat(proto).ok


def test_parity_check_fails_on_a_wrong_graph(tiny_export):
    # the graph of one set of weights checked against a model with other weights must fail
    _, res = tiny_export
    other = _randomized(1)
    images, mask = example_inputs(S, H, seed=0)
    rep = parity_check(res.onnx_path, other, images, mask, atol=1e-4, rtol=1e-3)
    assert not rep.ok and rep.max_abs["depth"] > 1e-3
    assert "FAILED" in rep.summary()


def _model(nodes, inputs, outputs, inits=(), opset=18):
    graph = helper.make_graph(nodes, "g", inputs, outputs, initializer=list(inits))
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])


def _vi(name, shape=(4,)):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, list(shape))


def test_unsupported_operators_are_reported():
    axes = helper.make_tensor("axes", TensorProto.INT64, [1], [0])
    m = _model(
        [helper.make_node("Relu", ["x"], ["a"], name="ok_relu"),
         helper.make_node("Unique", ["a"], ["u"], name="uniq"),
         helper.make_node("FusedMatMul", ["a", "a"], ["f"], name="ms_op", domain="com.microsoft"),
         helper.make_node("Resize", ["a", "", "scales"], ["r"], name="cubic", mode="cubic"),
         helper.make_node("Slice", ["a", "st", "en", "dyn_axes"], ["s"], name="slice_dyn"),
         helper.make_node("Squeeze", ["a", "axes"], ["q"], name="squeeze_const"),
         helper.make_node("Attention", ["a", "a", "a"], ["att"], name="attn23")],
        [_vi("x"), _vi("scales"), helper.make_tensor_value_info("st", TensorProto.INT64, [1]),
         helper.make_tensor_value_info("en", TensorProto.INT64, [1]),
         helper.make_tensor_value_info("dyn_axes", TensorProto.INT64, [1])],
        [_vi("u"), _vi("f"), _vi("r"), _vi("s"), _vi("q"), _vi("att")], inits=[axes])
    rep = check_tensorrt_compat(m)
    assert not rep.ok
    by_node = {i.node: i.reason for i in rep.issues}
    assert "unsupported" in by_node["uniq"]
    assert "custom-domain" in by_node["ms_op"]
    assert "cubic" in by_node["cubic"]
    assert "axes" in by_node["slice_dyn"]
    assert "not in the TensorRT" in by_node["attn23"]
    assert "squeeze_const" not in by_node and "ok_relu" not in by_node  # constant axes / plain ops pass
    assert "Unique" in rep.summary()


def test_opset_outside_trt_range_is_reported():
    m = _model([helper.make_node("Relu", ["x"], ["y"])], [_vi("x")], [_vi("y")], opset=21)
    rep = check_tensorrt_compat(m)
    assert not rep.ok and rep.issues[0].op_type == "opset"
    assert check_tensorrt_compat(_model([helper.make_node("Relu", ["x"], ["y"])], [_vi("x")], [_vi("y")])).ok


def test_math_attention_matches_sdpa():
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(2, 3, 4, 9, 8, generator=g) for _ in range(3))  # 5-D: windows as a batch dim
    bias = torch.randn(4, 9, 9, generator=g)
    ref = torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=bias)
    assert torch.allclose(math_attention(q, k, v, attn_mask=bias), ref, atol=1e-5)
    keep = torch.rand(9, 9, generator=g) > 0.3
    keep[:, 0] = True
    ref_b = torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=keep)
    assert torch.allclose(math_attention(q, k, v, attn_mask=keep), ref_b, atol=1e-5)
    with decomposed_attention():
        assert torch.nn.functional.scaled_dot_product_attention is math_attention
    assert torch.nn.functional.scaled_dot_product_attention is not math_attention


def test_bad_export_arguments(tmp_path):
    from omnibench.model import build_model

    m = build_model("tiny", "aha")
    with pytest.raises(InputError, match="opset"):
        export_onnx(m, tmp_path / "a.onnx", frames=2, height=H, opset=16)
    with pytest.raises(InputError, match=".onnx"):
        export_onnx(m, tmp_path / "a.txt", frames=2, height=H)
    with pytest.raises(InputError, match="no such file"):
        check_tensorrt_compat(tmp_path / "missing.onnx")
