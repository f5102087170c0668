"""Which ONNX operators TensorRT 10.x imports, and a check of an exported graph against that list.

TensorRT cannot run on this machine, so this list is how ONNX-graph compatibility with TensorRT 10.3
(JetPack 6.1/6.2 on Jetson Orin) is shown before the engine is built on the device.

Source: the ONNX-TensorRT parser's operator support matrix, ``docs/operators.md`` of
github.com/onnx/onnx-tensorrt, branch ``10.1-GA`` (commit 96e7811, "ONNX-TensorRT 10.1 GA
release", June 2024): "TensorRT 10.0 supports operators in the inclusive range of opset 9 to opset
20". That is the newest revision of the matrix in the sources available to us (the 10.2/10.3
revisions were not); we use it as the 10.3 list. Between releases 8.6-GA, 10.0-GA and 10.1-GA of
that file no supported operator was removed (checked by diffing the three revisions: 145 -> 149 ->
150 operators), so treating later releases as supersets is the conservative reading: a graph made
only of these operators, at opset 9..20, is expected to import into TensorRT 10.3. The
restrictions below are the ones that matrix states and that can be checked statically on a graph.
Operators the matrix lists as unsupported (``N``) are in :data:`TRT_UNSUPPORTED_OPS` so the report
can say "listed as unsupported" rather than "unknown". The opset-23 ``Attention`` operator is not
in the 10.x matrix at all (TensorRT 10.3 predates IAttention; docs/deploy.md), which is
why the exporter decomposes attention into MatMul/Softmax/MatMul.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omnibench.errors import DependencyError, InputError

#: The opset range the TensorRT 10.x ONNX parser accepts (docs/operators.md, 10.1-GA).
TRT_MIN_OPSET = 9
TRT_MAX_OPSET = 20
#: The TensorRT version this check speaks for (JetPack 6.1/6.2).
TRT_TARGET = "10.3"

#: Operators of the default ONNX domain marked supported ("Y") in the matrix.
TRT_SUPPORTED_OPS: frozenset[str] = frozenset("""
Abs Acos Acosh Add And ArgMax ArgMin Asin Asinh Atan Atanh AveragePool BatchNormalization Cast CastLike
Ceil Celu Clip Concat Constant ConstantOfShape Conv ConvTranspose Cos Cosh CumSum DeformConv DepthToSpace
DequantizeLinear Div Dropout Einsum Elu Equal Erf Exp Expand EyeLike Flatten Floor Gather GatherElements
GatherND Gelu Gemm GlobalAveragePool GlobalLpPool GlobalMaxPool Greater GreaterOrEqual GridSample
GroupNormalization GRU HardSigmoid HardSwish Hardmax Identity If ImageScaler InstanceNormalization IsInf
IsNaN LayerNormalization LeakyRelu Less LessOrEqual Log LogSoftmax Loop LRN LSTM LpNormalization LpPool
MatMul Max MaxPool Mean MeanVarianceNormalization Min Mish Mod Mul Neg NonMaxSuppression NonZero Not OneHot
Or Pad ParametricSoftplus Pow PRelu QuantizeLinear RandomNormal RandomNormalLike RandomUniform
RandomUniformLike Range Reciprocal ReduceL1 ReduceL2 ReduceLogSum ReduceLogSumExp ReduceMax ReduceMean
ReduceMin ReduceProd ReduceSum ReduceSumSquare Relu Reshape Resize ReverseSequence RNN RoiAlign Round
ScaledTanh Scan Scatter ScatterElements ScatterND Selu Shape Shrink Sigmoid Sign Sin Sinh Size Slice Softmax
Softplus Softsign SpaceToDepth Split Sqrt Squeeze Sub Sum Tan Tanh ThresholdedRelu Tile TopK Transpose
Trilu Unsqueeze Upsample Where Xor
""".split())

#: Operators the matrix lists with "N".
TRT_UNSUPPORTED_OPS: frozenset[str] = frozenset("""
AffineGrid Bernoulli BitShift BitwiseAnd BitwiseNot BitwiseOr BitwiseXor BlackmanWindow Col2Im CenterCropPad
Compress ConcatFromSequence ConvInteger DFT Det DynamicQuantizeLinear HammingWindow HannWindow ImageDecoder
MatMulInteger MaxRoiPool MaxUnpool MelWeightMatrix Multinomial NegativeLogLikelihoodLoss Optional
OptionalGetElement OptionalHasElement QLinearConv QLinearMatMul RegexFullMatch STFT SequenceAt
SequenceConstruct SequenceEmpty SequenceErase SequenceInsert SequenceLength SequenceMap
SoftmaxCrossEntropyLoss SplitToSequence StringConcat StringNormalizer StringSplit TfIdfVectorizer Unique
""".split())

#: Inputs (by position) that the matrix requires to be initializers / constants.
_CONSTANT_INPUTS: dict[str, tuple[int, str]] = {
    "Slice": (3, "`axes` must be an initializer"),
    "Squeeze": (1, "`axes` must be an initializer"),
    "Unsqueeze": (1, "`axes` must be a constant tensor"),
    "CumSum": (1, "`axis` must be an initializer"),
    "Pad": (3, "`axes` must be an initializer"),
    "TopK": (1, "`K` must be an initializer (and < 3840)"),
    **{op: (1, "`axes` must be an initializer") for op in (
        "ReduceL1", "ReduceL2", "ReduceLogSum", "ReduceLogSumExp", "ReduceMax", "ReduceMean", "ReduceMin",
        "ReduceProd", "ReduceSum", "ReduceSumSquare")},
}


@dataclass(frozen=True)
class OpIssue:
    """One problem: the node (name, operator, domain) and why TensorRT would reject it."""

    node: str
    op_type: str
    domain: str
    reason: str


@dataclass
class TrtCompatReport:
    """Result of :func:`check_tensorrt_compat`: ``ok`` when nothing blocks a TensorRT 10.3 import."""

    opset: int
    op_counts: dict[str, int]
    issues: list[OpIssue] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.issues

    def summary(self) -> str:
        """A short human-readable description (the CLI prints it)."""
        head = (f"TensorRT {TRT_TARGET} operator check: opset {self.opset}, {sum(self.op_counts.values())} nodes, "
                f"{len(self.op_counts)} operator types: {'OK' if self.ok else f'{len(self.issues)} problem(s)'}")
        lines = [head]
        for i in self.issues[:20]:
            lines.append(f"  - {i.op_type} ({i.domain or 'ai.onnx'}) at node {i.node!r}: {i.reason}")
        if len(self.issues) > 20:
            lines.append(f"  ... and {len(self.issues) - 20} more")
        for w in self.warnings:
            lines.append(f"  note: {w}")
        return "\n".join(lines)


def _onnx():
    try:
        import onnx
    except ImportError as e:
        raise DependencyError("the TensorRT operator check needs the 'onnx' package: pip install 'omnibench[onnx]'") from e
    return onnx


def _default_opset(model) -> int:
    for imp in model.opset_import:
        if imp.domain in ("", "ai.onnx"):
            return int(imp.version)
    return 0


def _walk_graph(graph, constants: set[str], issues: list[OpIssue], counts: Counter, types: Counter) -> None:
    onnx = _onnx()
    constants = set(constants) | {init.name for init in graph.initializer}
    for node in graph.node:
        domain = node.domain or ""
        op = node.op_type
        counts[op if domain in ("", "ai.onnx") else f"{domain}::{op}"] += 1
        name = node.name or (node.output[0] if node.output else op)
        if domain not in ("", "ai.onnx"):
            issues.append(OpIssue(name, op, domain, f"custom-domain operator ({domain}); TensorRT's ONNX parser "
                                                    "only imports the default domain without a plugin"))
        elif op in TRT_UNSUPPORTED_OPS:
            issues.append(OpIssue(name, op, domain, "listed as unsupported in the TensorRT ONNX operator matrix"))
        elif op not in TRT_SUPPORTED_OPS:
            issues.append(OpIssue(name, op, domain, "not in the TensorRT 10.x ONNX operator matrix (opset 9-20)"))
        else:
            attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
            if op in _CONSTANT_INPUTS:
                idx, why = _CONSTANT_INPUTS[op]
                if len(node.input) > idx and node.input[idx] and node.input[idx] not in constants:
                    issues.append(OpIssue(name, op, domain, why))
            if op == "Resize":
                mode = attrs.get("mode", b"nearest")
                mode = mode.decode() if isinstance(mode, bytes) else str(mode)
                if mode not in ("nearest", "linear"):
                    issues.append(OpIssue(name, op, domain, f"Resize mode {mode!r}; TensorRT supports nearest and linear"))
                if int(attrs.get("antialias", 0)):
                    issues.append(OpIssue(name, op, domain, "Resize antialiasing is not supported"))
                ctm = attrs.get("coordinate_transformation_mode", b"half_pixel")
                ctm = ctm.decode() if isinstance(ctm, bytes) else str(ctm)
                if ctm not in ("half_pixel", "pytorch_half_pixel", "tf_half_pixel_for_nn", "asymmetric",
                               "align_corners"):
                    issues.append(OpIssue(name, op, domain, f"Resize coordinate_transformation_mode {ctm!r} unsupported"))
            if op in ("MaxPool", "AveragePool", "LpPool"):
                dil = attrs.get("dilations")
                if dil and any(int(d) != 1 for d in dil):
                    issues.append(OpIssue(name, op, domain, "`dilations` must be empty or all ones"))
                ks = attrs.get("kernel_shape")
                if op != "LpPool" and ks is not None and len(ks) not in (2, 3):
                    issues.append(OpIssue(name, op, domain, "2D or 3D pooling only"))
                if op == "MaxPool" and len(node.output) > 1 and node.output[1]:
                    issues.append(OpIssue(name, op, domain, "the `Indices` output is unsupported"))
            if op == "LayerNormalization" and len([o for o in node.output if o]) > 1:
                issues.append(OpIssue(name, op, domain, "only the first output `Y` is supported"))
            if op == "ScatterND" and attrs.get("reduction", b"none") not in (b"none", "none"):
                issues.append(OpIssue(name, op, domain, "`reduction` is not supported"))
            if op == "TopK" and int(attrs.get("sorted", 1)) != 1:
                issues.append(OpIssue(name, op, domain, "`sorted` must be 1"))
        if op == "Constant":
            constants.update(o for o in node.output if o)
        for a in node.attribute:
            if a.type == onnx.AttributeProto.GRAPH:
                _walk_graph(a.g, constants, issues, counts, types)
            elif a.type == onnx.AttributeProto.GRAPHS:
                for g in a.graphs:
                    _walk_graph(g, constants, issues, counts, types)
    for vi in list(graph.input) + list(graph.output) + list(graph.value_info):
        t = vi.type.tensor_type
        if t.elem_type:
            types[onnx.TensorProto.DataType.Name(t.elem_type)] += 1
    for init in graph.initializer:
        types[onnx.TensorProto.DataType.Name(init.data_type)] += 1


def check_tensorrt_compat(model: Any) -> TrtCompatReport:
    """Check an ONNX model (path or ``onnx.ModelProto``) against the TensorRT 10.x operator matrix.

    Problems (``report.issues``, making ``report.ok`` False): operators outside the matrix or
    listed unsupported, custom domains, statically checkable restrictions (constant ``axes``/``K``
    inputs, Resize modes, pooling dilations, extra LayerNormalization outputs), and an opset outside
    9..20. Warnings: DOUBLE tensors (TensorRT casts them down to FLOAT).
    """
    onnx = _onnx()
    if isinstance(model, (str, Path)):
        path = Path(model)
        if not path.is_file():
            raise InputError(f"ONNX model {path}: no such file")
        try:
            model = onnx.load(str(path), load_external_data=False)
        except Exception as e:  # noqa: BLE001 - onnx raises DecodeError / google.protobuf errors
            raise InputError(f"ONNX model {path}: cannot be parsed ({e})") from None
    opset = _default_opset(model)
    issues: list[OpIssue] = []
    counts: Counter = Counter()
    types: Counter = Counter()
    _walk_graph(model.graph, set(), issues, counts, types)
    if not TRT_MIN_OPSET <= opset <= TRT_MAX_OPSET:
        issues.insert(0, OpIssue("<model>", "opset", "", f"default-domain opset {opset} is outside the range "
                                                           f"{TRT_MIN_OPSET}..{TRT_MAX_OPSET} TensorRT 10.x imports"))
    warnings = []
    if types.get("DOUBLE"):
        warnings.append("DOUBLE tensors present; TensorRT casts them down to FLOAT")
    if types.get("UINT8"):
        warnings.append("UINT8 tensors present; TensorRT supports UINT8 only as network input/output")
    return TrtCompatReport(opset=opset, op_counts=dict(sorted(counts.items())), issues=issues, warnings=warnings)
