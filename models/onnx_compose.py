"""An adapted model's ONNX graph, composed from the base's graph and the fitted arrays, without torch.

Every fitted form (models/fitted.py) becomes nodes of one graph with the base card's contract: input `strain`
(batch, 6) normalised, output `points` (batch, 20, 3) mm, so the daemon runs any of them unchanged.

- `Recalibrated`: MatMul + Add in front (x' = A x + b), then the base's own nodes (copied under a prefix,
  their input renamed to x'); with a residual, [latent, x'_i x'_j] · R behind, added to the base's points
  (the latent is the base graph's encoder output, models/base_runtime.py). Parts of a blend that share
  one recalibration share one copy of the base.
- `Ridge`: c + x W₁ + (x_i x_j) W₂ (the quadratic terms by two Gathers and a Mul).
- `MLP`: MatMul + Add per layer, GELU as x · ½ (1 + erf(x / √2)) (what torch exports for nn.GELU).
- `Blend`: w · first + (1 − w) · second.
- `TorchModule`: the module exported by torch (models/export.py), its nodes copied under a prefix.
"""

from __future__ import annotations

import math

import numpy as np
from shapesense.host.model_card import INPUT_NAME, OUTPUT_NAME
from shapesense.models.base_runtime import latent_output
from shapesense.models.fitted import MLP, POINTS, Blend, Recalibrated, Ridge, TorchModule

OPSET = 17  # the base graph's (LayerNormalization needs 17)


class _Graph:
    """Nodes and initializers being assembled, with unique names."""

    def __init__(self):
        self.nodes, self.initializers, self.count = [], [], 0
        self.shared: dict = {}  # (base, A, b) -> (x', points, latent) already emitted

    def unique(self, hint: str) -> str:
        """A fresh tensor name."""
        self.count += 1
        return f"{hint}_{self.count}"

    def const(self, value: np.ndarray, hint: str) -> str:
        """An initializer (float32, or int64 for integer arrays); its name."""
        from onnx import numpy_helper

        value = np.asarray(value)
        value = value.astype(np.int64 if value.dtype.kind in "iu" else np.float32)
        name = self.unique(hint)
        self.initializers.append(numpy_helper.from_array(value, name))
        return name

    def op(self, op_type: str, inputs: list[str], hint: str | None = None, **attributes) -> str:
        """One node with one output; the output's name."""
        from onnx import helper

        out = self.unique(hint or op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], name=out, **attributes))
        return out

    def inline(self, proto, prefix: str, source: str) -> dict[str, str]:
        """Copies a graph's nodes and initializers under `prefix`, its input fed by tensor `source`; returns
        {original name: name here} for its outputs and every named tensor asked for later (prefix + name)."""
        from onnx import ModelProto, compose

        copy = ModelProto()
        copy.CopyFrom(proto)
        del copy.metadata_props[:]
        renamed = compose.add_prefix(copy, prefix)
        graph_input = renamed.graph.input[0].name
        for node in renamed.graph.node:
            for i, name in enumerate(node.input):
                if name == graph_input:
                    node.input[i] = source
        self.nodes.extend(renamed.graph.node)
        self.initializers.extend(renamed.graph.initializer)
        return {o.name[len(prefix) :]: o.name for o in renamed.graph.output}


def _quadratic(g: _Graph, x: str, sensors: int = 6) -> str:
    """[x_i x_j (i <= j)] of a (B, S) tensor: (B, S(S+1)/2)."""
    i, j = np.triu_indices(sensors)
    first = g.op("Gather", [x, g.const(i, "quad_i")], axis=1)
    second = g.op("Gather", [x, g.const(j, "quad_j")], axis=1)
    return g.op("Mul", [first, second], "quadratic")


def _points(g: _Graph, flat: str) -> str:
    """(B, 60) -> (B, 20, 3)."""
    return g.op("Reshape", [flat, g.const(np.array([-1, POINTS, 3]), "points_shape")], "points")


def _recalibrated(g: _Graph, form: Recalibrated, x: str) -> str:
    key = (id(form.base), form.matrix.tobytes(), form.offset.tobytes())
    if key not in g.shared:
        xr = g.op("Add", [g.op("MatMul", [x, g.const(form.matrix.T, "recal_matrix_t")]), g.const(form.offset, "b")])
        prefix = f"base{len(g.shared)}/"
        outputs = g.inline(form.base.proto, prefix, xr)
        g.shared[key] = (xr, outputs[OUTPUT_NAME], prefix + latent_output(form.base.proto))
    xr, points, latent = g.shared[key]
    if form.residual is None:
        return points
    r = form.residual  # rows: [1, latent (D), quadratic terms (21)]
    d = r.shape[0] - 1 - 21
    flat = g.op("MatMul", [latent, g.const(r[1 : 1 + d], "residual_latent")])
    flat = g.op("Add", [flat, g.op("MatMul", [_quadratic(g, xr), g.const(r[1 + d :], "residual_quadratic")])])
    flat = g.op("Add", [flat, g.const(r[0], "residual_intercept")])
    return g.op("Add", [points, _points(g, flat)], "corrected")


def _ridge(g: _Graph, form: Ridge, x: str) -> str:
    w = form.weights  # rows: [1, x (6), quadratic terms (21)]
    flat = g.op("Add", [g.op("MatMul", [x, g.const(w[1:7], "ridge_linear")]), g.const(w[0], "ridge_intercept")])
    flat = g.op("Add", [flat, g.op("MatMul", [_quadratic(g, x), g.const(w[7:], "ridge_quadratic")])])
    return _points(g, flat)


def _mlp(g: _Graph, form: MLP, x: str) -> str:
    h = x
    for layer, (w, c) in enumerate(zip(form.weights, form.biases, strict=True)):
        h = g.op("Add", [g.op("MatMul", [h, g.const(w, "mlp_weight")]), g.const(c, "mlp_bias")])
        if layer < len(form.weights) - 1:
            erf = g.op("Erf", [g.op("Div", [h, g.const(np.float32(math.sqrt(2.0)), "sqrt2")])])
            h = g.op("Mul", [h, g.op("Mul", [g.op("Add", [erf, g.const(np.float32(1.0), "one")]),
                                             g.const(np.float32(0.5), "half")])], "gelu")  # fmt: skip
    h = g.op("Mul", [h, g.const(np.float32(form.scale), "mlp_scale")])
    return _points(g, g.op("Add", [h, g.const(form.mean.reshape(-1), "mlp_mean")]))


def _torch(g: _Graph, form: TorchModule, x: str) -> str:
    import onnx
    from shapesense.models.export import export_onnx

    proto = onnx.load_from_string(export_onnx(form.module, sensors=6))
    return g.inline(proto, f"torch{g.count}/", x)[OUTPUT_NAME]


def _emit(g: _Graph, form, x: str) -> str:
    """The nodes of one fitted form on input tensor x; the name of its (B, 20, 3) output."""
    if isinstance(form, Blend):
        first, second = _emit(g, form.first, x), _emit(g, form.second, x)
        weighted = g.op("Mul", [first, g.const(np.float32(form.weight), "blend_weight")])
        return g.op("Add", [weighted, g.op("Mul", [second, g.const(np.float32(1.0 - form.weight), "blend_rest")])])
    emitters = {Recalibrated: _recalibrated, Ridge: _ridge, MLP: _mlp, TorchModule: _torch}
    if type(form) not in emitters:
        raise TypeError(f"not a fitted form: {type(form).__name__}")
    return emitters[type(form)](g, form, x)


def compose(form, sensors: int = 6):
    """The ONNX ModelProto of a fitted form: `strain` (batch, 6) float32 -> `points` (batch, 20, 3) mm."""
    from onnx import TensorProto, checker, helper

    g = _Graph()
    out = _emit(g, form, INPUT_NAME)
    g.nodes.append(helper.make_node("Identity", [out], [OUTPUT_NAME], name="output"))
    graph = helper.make_graph(
        g.nodes,
        "shapesense_adapted",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", sensors])],
        [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["batch", POINTS, 3])],
        g.initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="shapesense")
    model.ir_version = 8
    checker.check_model(model)
    return model
