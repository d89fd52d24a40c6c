"""The base model for adaptation without torch: its ONNX graph in onnxruntime, its card and normalisation.

Adaptation's forward passes through the frozen base (the recalibration's Levenberg–Marquardt fit, the
residual's features, cross-validation's predictions) need the base's points and, for `recal+residual`, its
latent: the encoder's output, the input of the decoder. The shipped graph has one output (`points`); the
latent is the output of the encoder's final LayerNorm (the node whose scale is the initializer
`LATENT_SCALE`), which this adds as a second output of a copy of the graph. The base's file is not changed,
so its model id stays. Where a method needs torch (`paper`, `recal+decoder`), `torch_bundle()` loads the
same base's weights (models/bundle.py), imported only then.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from functools import cached_property
from pathlib import Path

import numpy as np
from shapesense.host import model_card as mc
from shapesense.models.normalise import Normalisation

LATENT_SCALE = "model.encoder.norm.weight"  # the encoder's final LayerNorm: its output is the latent (B, D)
LATENT_NAME = "latent"
FORWARD_BATCH = 8192  # rows per onnxruntime call: bounds the activations' memory at a few hundred MB
RECENT = 8  # forward results kept for inputs asked again


class BaseRuntime:
    """A base model directory in onnxruntime: points (B, 20, 3) mm and latent (B, D) of normalised strains (B, 6)."""

    def __init__(self, directory: Path):
        import onnx
        import onnxruntime as ort

        self.directory = Path(directory)
        try:
            self.card = json.loads((self.directory / "card.json").read_text())
            self.proto = onnx.load(str(self.directory / "model.onnx"))
        except (OSError, ValueError) as exc:
            raise ValueError(f"{self.directory}: not a loadable model ({str(exc).splitlines()[0]})") from exc
        if self.card.get(mc.KIND) != "base":
            raise ValueError(
                f"{self.directory} is an adapted model ({self.card.get(mc.MODEL_ID)}): adapt from a base model"
            )
        self.norm = Normalisation.from_dict(self.card[mc.NORMALISATION])
        self.config = dict(self.card[mc.CONFIG])
        self.latent_size = int(self.config["d_model"])
        with_latent = onnx.ModelProto()
        with_latent.CopyFrom(self.proto)
        del with_latent.metadata_props[:]
        with_latent.graph.output.append(
            onnx.helper.make_tensor_value_info(latent_output(self.proto), onnx.TensorProto.FLOAT, ["batch", None])
        )
        options = ort.SessionOptions()
        options.log_severity_level = 3
        # no busy-waiting between the fits' calls: the MLPs train beside (a thread), and auto ran 14 % faster
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(
            with_latent.SerializeToString(), options, providers=["CPUExecutionProvider"]
        )
        self._outputs = [o.name for o in self.session.get_outputs()]
        self._recent: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()

    @property
    def model_id(self) -> str | None:
        """The base's model id (its card's)."""
        return self.card.get(mc.MODEL_ID)

    def points_and_latent(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(points (B, 20, 3) mm, latent (B, D)) of normalised strains x (B, 6), read-only: the same inputs
        asked again (cross-validation's methods on one recalibration) are answered from the last few."""
        x = np.ascontiguousarray(x, np.float32).reshape(-1, 6)
        key = hashlib.blake2b(x.tobytes(), digest_size=16).digest()
        if key in self._recent:
            self._recent.move_to_end(key)
            return self._recent[key]
        if len(x) <= FORWARD_BATCH:
            points, latent = self.session.run(self._outputs, {mc.INPUT_NAME: x})
        else:
            parts = [self.points_and_latent(x[i : i + FORWARD_BATCH]) for i in range(0, len(x), FORWARD_BATCH)]
            points, latent = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        points.flags.writeable = latent.flags.writeable = False
        self._recent[key] = points, latent
        if len(self._recent) > RECENT:
            self._recent.popitem(last=False)
        return points, latent

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Points (B, 20, 3) mm of normalised strains x (B, 6)."""
        return self.points_and_latent(x)[0]

    @cached_property
    def torch_bundle(self):
        """The same base loaded with torch (models/bundle.py), for the methods that fine-tune the network."""
        from shapesense.models import bundle

        return bundle.load(self.directory)


def latent_output(proto) -> str:
    """The name of the base graph's latent tensor: the output of the LayerNorm scaled by LATENT_SCALE."""
    for node in proto.graph.node:
        if node.op_type == "LayerNormalization" and len(node.input) > 1 and node.input[1] == LATENT_SCALE:
            return node.output[0]
    raise ValueError(f"the base graph has no encoder LayerNorm scaled by {LATENT_SCALE}: not a ShapeNet export")
