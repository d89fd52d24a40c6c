"""The network, its loss, meta-learning pieces, ONNX export and the shipped base model."""

from __future__ import annotations

import json

import numpy as np
import onnxruntime as ort
import pytest
import torch
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models import bundle, model_files
from shapesense.models.evaluate import OnnxModel, curvature_metric
from shapesense.models.export import export_onnx
from shapesense.models.meta import MetaConfig, first_trainable_stage, meta_gradients, trainable_names, virtual_tasks
from shapesense.models.network import ModelConfig, ShapeNet, curvature_term, grid_adjacency, shape_loss


@pytest.fixture(scope="module")
def model() -> ShapeNet:
    torch.manual_seed(0)
    net = ShapeNet(ModelConfig())
    net.out_scale.fill_(3.0)
    return net.eval()


def test_shapes_and_parts_compose(model):
    x = torch.randn(5, 6)
    y = model(x)
    assert y.shape == (5, 20, 3)
    for stop in range(6):
        assert torch.allclose(model(model(x, stop=stop), start=stop), y, atol=1e-5)


def test_grid_graph_is_the_4x5_neighbourhood():
    adj = grid_adjacency()
    degrees = adj.sum(1) - 1  # without the self loop
    assert adj.shape == (20, 20) and bool((adj == adj.T).all())
    assert sorted(degrees.tolist()).count(2) == 4  # the four corners
    assert int(degrees.sum()) == 2 * (5 * 3 + 4 * 4)  # 31 grid edges
    assert adj[10, 6] and adj[10, 14] and adj[10, 9] and adj[10, 11] and not adj[10, 12]  # point 11's neighbours


def test_curvature_term_is_zero_for_planes_and_counts_interior_second_differences():
    flat = torch.zeros(1, 20, 3)
    assert float(curvature_term(flat)) == 0.0
    grid = torch.zeros(1, 5, 4, 3)
    grid[0, 2, 1, 2] = 1.0  # one interior point raised by 1 mm
    c = curvature_term(grid.reshape(1, 20, 3))
    # along the columns: |-2| at the point, 1 at two neighbour columns -> mean over 6 interior nodes = 4/6;
    # along the rows: -2 at the point, +1 at the row neighbour that is interior -> (2 + 1) / 6
    assert float(c) == pytest.approx(4 / 6 + 3 / 6)
    assert curvature_metric(grid.reshape(1, 20, 3).numpy())[0] == pytest.approx(2.0)
    loss = shape_loss(flat, flat + 1.0)
    assert float(loss) == pytest.approx(1.0)


def test_unfreeze_ratio_picks_the_last_decoder_tensors(model):
    names = trainable_names(model, 0.3)
    assert names == ["decoder.gat2.bias", "decoder.head.weight", "decoder.head.bias"]
    assert first_trainable_stage(model, names) == 4  # the gat2 aggregation output is cached
    assert len(trainable_names(model, 1.0)) == 11 and first_trainable_stage(model, trainable_names(model, 1.0)) == 0


def test_virtual_tasks_follow_the_augmentation_ranges():
    gen = torch.Generator().manual_seed(0)
    x = torch.zeros(64, 6)
    y = torch.randn(64, 20, 3)
    cfg = MetaConfig(tasks=7, task_samples=16, noise=(0.0, 0.0))
    xs, ys = virtual_tasks(x, y, cfg, gen)
    assert xs.shape == (7, 16, 6) and ys.shape == (7, 16, 20, 3)
    offsets = xs[:, 0, :]  # zero input, no noise: the offset alone
    assert float(offsets.abs().max()) <= 0.4 and bool((xs == xs[:, :1]).all())
    scaled, _ = virtual_tasks(torch.ones(64, 6), y, MetaConfig(tasks=50, offset=(0, 0), noise=(0, 0)), gen)
    assert 0.8 <= float(scaled.min()) and float(scaled.max()) <= 1.2


@pytest.mark.parametrize("inner", ["decoder", "full", "recal"])
def test_meta_gradients_cover_every_parameter_including_the_encoder(model, inner):
    torch.backends.mha.set_fastpath_enabled(False)
    gen = torch.Generator().manual_seed(1)
    x, y = torch.randn(32, 6), torch.randn(32, 20, 3)
    cfg = MetaConfig(tasks=3, inner_steps=3, task_samples=16, inner=inner)
    grads, loss = meta_gradients(model, x, y, cfg, gen)
    assert set(grads) == {n for n, _ in model.named_parameters()}
    assert float(grads["encoder.embed.weight"].abs().sum()) > 0  # outer update touches the encoder
    assert np.isfinite(loss)


def test_onnx_export_has_a_dynamic_batch_and_matches_torch(model):
    session = ort.InferenceSession(export_onnx(model), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    for batch in (1, 3, 1000):  # the example batch is 2: other sizes must work
        x = rng.normal(0, 1, (batch, 6)).astype(np.float32)
        out = session.run(None, {"strain": x})[0]
        with torch.no_grad():
            ref = model(torch.from_numpy(x)).numpy()
        assert out.shape == (batch, 20, 3)
        assert np.abs(out - ref).max() < 1e-4  # mm


@pytest.mark.parametrize(
    "cfg",
    [
        ModelConfig(sensor_tokens=True, d_model=32, ff_dim=64),
        ModelConfig(use_transformer=False, use_gnn=False),
        ModelConfig(gat_heads=(3, 2), d_model=32, ff_dim=64),
    ],
    ids=["six-tokens", "ablations", "multi-head-gat"],
)
def test_every_configuration_exports_the_same_function(cfg):
    torch.manual_seed(1)
    net = ShapeNet(cfg).eval()
    x = np.random.default_rng(1).normal(0, 1, (7, 6)).astype(np.float32)
    out = ort.InferenceSession(export_onnx(net), providers=["CPUExecutionProvider"]).run(None, {"strain": x})[0]
    with torch.no_grad():
        assert np.abs(out - net(torch.from_numpy(x)).numpy()).max() < 1e-4


def test_the_inference_form_trains_as_the_network(model):
    from shapesense.models.export import InferenceForm

    x, target = torch.randn(9, 6), torch.randn(9, 20, 3)
    grads = []
    for net in (model, InferenceForm(model)):
        model.zero_grad()
        shape_loss(net(x), target).backward()
        grads.append({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None})
    model.zero_grad()
    assert grads[0].keys() == grads[1].keys() and len(grads[0]) > 20
    for name, grad in grads[0].items():  # the rewritten GAT (α·EW + lW, matrix-product scores) has the same gradients
        assert torch.allclose(grads[1][name], grad, rtol=1e-3, atol=1e-5), name


def test_one_token_attention_is_folded_out_of_the_exported_graph(model):
    import onnx

    graph = onnx.load_from_string(export_onnx(model)).graph
    ops = [node.op_type for node in graph.node]
    assert ops.count("Softmax") == 2  # the two graph-attention layers; none left in the encoder
    computing = [op for op in ops if op != "Constant"]  # the training graph has several hundred nodes in all
    assert ops.count("Shape") <= 1 and len(computing) < 110  # no per-call shape arithmetic


@pytest.mark.skipif(not (SHIPPED_BASE_MODEL / "model.onnx").exists(), reason="no shipped base model")
def test_shipped_onnx_matches_shipped_weights_and_card():
    shipped = bundle.load(SHIPPED_BASE_MODEL)
    card = json.loads((SHIPPED_BASE_MODEL / "card.json").read_text())
    assert card["kind"] == "base" and card["output"]["units"] == "mm" and card["protocol_version"] >= 1
    assert card["weights_sha256"] == model_files.file_sha256(SHIPPED_BASE_MODEL / "model.pt")
    onnx_model = OnnxModel(SHIPPED_BASE_MODEL)
    assert onnx_model.card["model_id"] == card["model_id"]  # the card travels inside the ONNX file too
    counts = np.random.default_rng(3).normal(0, 2e6, (1000, 6))
    with torch.no_grad():
        ref = shipped.model(torch.from_numpy(shipped.norm.inputs(counts))).numpy()
    assert np.abs(onnx_model.predict(counts) - ref).max() < 1e-4
    assert card["metrics"]["test"]["mean_distance_mm"] < 1.0
    assert (SHIPPED_BASE_MODEL / "model.onnx").stat().st_size + (SHIPPED_BASE_MODEL / "model.pt").stat().st_size < 8e6
