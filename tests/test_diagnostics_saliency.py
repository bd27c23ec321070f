import numpy as np
import pytest
import torch
from torch import nn

from misreward.diagnostics import SelectColumns, finite_difference, saliency, saliency_figure, saliency_summary
from misreward.errors import MisrewardError
from misreward.reward.model import RewardModel

W = np.array([0.5, -2.0, 0.0, 3.0])


def test_saliency_of_a_linear_reward_is_its_weight_vector_at_every_step():
    x = np.random.default_rng(0).normal(size=(5, 7, 4))
    g = saliency(lambda f: f @ W + 1.0, x)  # a NumPy callable: finite differences
    assert g.shape == x.shape
    np.testing.assert_allclose(g, np.broadcast_to(W, x.shape), atol=1e-6)
    lin = nn.Linear(4, 1)
    with torch.no_grad():
        lin.weight.copy_(torch.tensor(W[None], dtype=torch.float32))
    module = nn.Sequential(lin, nn.Flatten(0))  # (B, 4) -> (B,)
    np.testing.assert_allclose(saliency(module, x[0]), np.broadcast_to(W, (7, 4)), atol=1e-6)


def test_finite_differences_match_autograd_on_a_reward_model():
    torch.manual_seed(0)
    model = RewardModel([f"f{i}" for i in range(6)], (32, 16), mean=np.full(6, 0.3), std=np.full(6, 2.0))
    x = np.random.default_rng(1).normal(size=(40, 6))
    auto = saliency(model.predict, x)  # a bound method of a torch module: autograd
    fd = finite_difference(lambda f: model.predict(f).astype(np.float64), x)
    assert np.abs(auto).max() > 1e-3
    np.testing.assert_allclose(fd, auto, atol=2e-3 * np.abs(auto).max())
    # float64 NumPy reward: tight agreement with the analytic gradient of a quadratic
    g = finite_difference(lambda f: (f ** 2).sum(1), x)
    np.testing.assert_allclose(g, 2 * x, atol=1e-6)


def test_select_columns_differentiates_only_the_selected_columns():
    torch.manual_seed(0)
    model = RewardModel(["a", "b"], (8,))
    sel = SelectColumns(model, [1, 3], 4)
    x = np.random.default_rng(2).normal(size=(10, 4)).astype(np.float32)
    g = saliency(sel, x)
    assert np.all(g[:, [0, 2]] == 0)
    np.testing.assert_allclose(g[:, [1, 3]], saliency(model, x[:, [1, 3]]), atol=1e-7)
    np.testing.assert_allclose(sel(x), model.predict(x[:, [1, 3]]), atol=1e-7)


def test_summary_ranks_features_by_gradient_times_scale():
    x = np.random.default_rng(3).normal(size=(6, 10, 3)) * np.array([1.0, 10.0, 0.1])
    s = saliency_summary(lambda f: f @ np.array([1.0, 1.0, 1.0]), x, feature_names=["a", "b", "c"])
    assert s["ranking"] == ["b", "a", "c"]
    np.testing.assert_allclose(s["mean"], 1.0, atol=1e-6)
    assert s["positive_frac"].tolist() == [1.0, 1.0, 1.0]


def test_bad_inputs_raise_one_line_errors():
    with pytest.raises(MisrewardError, match="NaN"):
        saliency(lambda f: f.sum(1), np.array([[1.0, np.nan]]))
    with pytest.raises(MisrewardError, match="dimensions"):
        saliency(lambda f: f.sum(1), np.ones(3))
    with pytest.raises(MisrewardError, match=r"\(B,\)"):
        saliency(lambda f: f, np.ones((4, 2)))
    with pytest.raises(MisrewardError, match="method"):
        saliency(lambda f: f.sum(1), np.ones((4, 2)), method="magic")


def test_heatmap_has_one_row_per_feature():
    fig = saliency_figure(np.random.default_rng(0).normal(size=(20, 3)), ["a", "b", "c"])
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["a", "b", "c"]
    assert ax.images[0].get_array().shape == (3, 20)
