"""The fitted forms without torch: each composed graph computes its form, the numpy MLP takes torch's Adam steps,
the forward-difference Jacobian through the ONNX base matches autodiff, the base runtime's recent forwards."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
import torch
from adaptation_fixtures import base, patch_c, torch_base, xy  # noqa: F401 (fixtures)
from shapesense.models.export import InferenceForm
from shapesense.models.fits import fit_methods

JACOBIAN_WITHIN = 0.05  # the forward-difference input Jacobian against forward-mode autodiff (models/MODEL.md)


@pytest.mark.slow  # training or fitting: not in make test-fast
def test_every_fitted_form_composes_into_a_graph_that_computes_it(base, torch_base, patch_c):
    from shapesense.models.adapt_methods import network_module
    from shapesense.models.fitted import Blend
    from shapesense.models.onnx_compose import compose

    x, y = xy(base, patch_c)
    forms = fit_methods(("recal", "recal+residual", "ridge", "mlp", "paper"), base, x[:170], y[:170])
    forms["blend, one recalibration"] = Blend(forms["recal"], forms["recal+residual"], 0.35)
    forms["blend from scratch"] = Blend(forms["mlp"], forms["ridge"], 0.65)
    xt = x[200:700]
    for name, form in forms.items():
        session = ort.InferenceSession(compose(form).SerializeToString(), providers=["CPUExecutionProvider"])
        composed = session.run(None, {"strain": xt})[0]
        assert np.abs(composed - form.predict(xt)).max() < 1e-4, name
    shared = compose(forms["blend, one recalibration"]).graph.initializer  # one copy of the base, not two
    assert len(shared) < 1.2 * len(compose(forms["recal+residual"]).graph.initializer)
    # independent implementations of the same functions in torch: the recalibrated network with its
    # residual (models/adapters.py), and the MLP as torch layers with torch's GELU
    with torch.no_grad():
        module = network_module(torch_base.model, forms["recal+residual"])
        assert np.abs(module(torch.from_numpy(xt)).numpy() - forms["recal+residual"].predict(xt)).max() < 1e-3
        mlp = forms["mlp"]
        h = torch.from_numpy(xt)
        for layer, (w, c) in enumerate(zip(mlp.weights, mlp.biases, strict=True)):
            h = h @ torch.from_numpy(w) + torch.from_numpy(c)
            h = torch.nn.functional.gelu(h) if layer < 2 else h
        reference = (h.reshape(-1, 20, 3) * mlp.scale + torch.from_numpy(mlp.mean)).numpy()
    assert np.abs(reference - mlp.predict(xt)).max() < 1e-4


def test_the_mlp_fit_takes_torch_adams_steps_on_torch_gelu_layers():
    from shapesense.models.mlp_fit import LR, WEIGHT_DECAY, fit_mlps, initial_parameters

    rng = np.random.default_rng(8)
    x = rng.normal(size=(2, 40, 6)).astype(np.float32)  # two models side by side, a mask each
    y = rng.normal(size=(2, 40, 20, 3)).astype(np.float32)
    masks = rng.random((2, 40)) < 0.7
    steps = 25
    ours = fit_mlps(x, y, masks, steps=steps, seed=4)
    for m in range(2):
        start = [p[m] for p in initial_parameters(2, 6, 60, 4)]
        params = [torch.from_numpy(p.copy()).requires_grad_(True) for p in start]
        chosen = y[m][masks[m]].reshape(-1, 60)
        mean = torch.from_numpy(chosen.mean(axis=0))
        scale = float(max((chosen - chosen.mean(axis=0)).std(), 1e-3))
        optimiser = torch.optim.Adam(params, lr=LR, weight_decay=WEIGHT_DECAY)
        xm, ym = torch.from_numpy(x[m][masks[m]]), torch.from_numpy(chosen)
        for _ in range(steps):
            optimiser.zero_grad()
            h = torch.nn.functional.gelu(xm @ params[0] + params[1])
            h = torch.nn.functional.gelu(h @ params[2] + params[3])
            (((h @ params[4] + params[5]) * scale + mean - ym) ** 2).mean().backward()
            optimiser.step()
        trained = [p.detach().numpy() for p in params]
        assert not np.allclose(trained[0], start[0], atol=1e-3)  # it moved
        np.testing.assert_allclose(ours[m].weights[0], trained[0], atol=2e-4)
        np.testing.assert_allclose(ours[m].weights[2], trained[4], atol=2e-4)
        np.testing.assert_allclose(ours[m].biases[2], trained[5][0], atol=2e-4)


def test_the_forward_difference_jacobian_matches_forward_mode_autodiff(base, torch_base):
    from shapesense.models.export import InferenceForm
    from shapesense.models.recalibration import input_jacobian
    from torch.func import jvp, vmap

    x = np.random.default_rng(4).normal(0, 1, (40, 6)).astype(np.float32)
    out, approx = input_jacobian(base, x)  # forward differences through the ONNX graph
    form = InferenceForm(torch_base.model).eval()

    def along(direction: torch.Tensor):
        xt = torch.from_numpy(x)
        return jvp(lambda z: form(z).reshape(len(z), -1), (xt,), (direction.expand_as(xt),))

    outputs, tangents = vmap(along)(torch.eye(6))  # (6, B, 60) each: forward-mode autodiff through torch
    exact = tangents.permute(1, 2, 0).detach().numpy()
    assert np.abs(out - outputs[0].detach().numpy()).max() < 1e-4
    assert float(np.linalg.norm(approx - exact) / np.linalg.norm(exact)) < JACOBIAN_WITHIN
    _, reused = input_jacobian(base, x, out=base(x).reshape(len(x), -1))  # the outputs already known
    assert np.abs(reused - approx).max() < 2e-3


def test_the_base_runtime_answers_inputs_asked_again_from_its_recent_forwards(base, torch_base):
    from shapesense.models.base_runtime import RECENT

    x = np.random.default_rng(9).normal(size=(50, 6)).astype(np.float32)
    points, latent = base.points_and_latent(x)
    assert base.points_and_latent(x.copy())[0] is points  # the same inputs: no second forward
    with pytest.raises(ValueError):
        points[0, 0, 0] = 1.0  # read-only: a caller cannot spoil what the next one gets
    with torch.no_grad():
        form = InferenceForm(torch_base.model).eval()
        assert np.abs(points - form(torch.from_numpy(x)).numpy()).max() < 1e-4  # the base's function
        assert np.abs(latent - form.encode(torch.from_numpy(x)).numpy()).max() < 1e-4  # and its latent
    for k in range(RECENT):
        base.points_and_latent(x + k + 1)
    assert base.points_and_latent(x)[0] is not points  # forgotten after RECENT others
