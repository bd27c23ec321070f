import numpy as np
import pytest

from misreward.diagnostics import feature_correlations, feature_spread, off_support, scatter_figure, spread_figure
from misreward.errors import MisrewardError


def test_spread_of_a_hand_made_trajectory():
    x = np.array([[0.0, 5.0], [2.0, 5.0], [4.0, 5.0]])
    s = feature_spread(x)
    np.testing.assert_allclose(s["range"], [4.0, 0.0])
    np.testing.assert_allclose(s["var"], [8 / 3, 0.0])
    np.testing.assert_allclose(s["std"], [np.sqrt(8 / 3), 0.0])


def test_spread_over_a_set_per_trajectory_pooled_and_padding():
    a = [[0.0], [2.0], [99.0]]  # last step is padding (length 2)
    b = [[10.0], [10.0], [10.0]]
    x = np.array([a, b])
    per = feature_spread(x, lengths=[2, 3])
    np.testing.assert_allclose(per["range"], [1.0])  # mean of 2 and 0
    np.testing.assert_allclose(per["std"], [0.5])  # mean of 1 and 0
    pooled = feature_spread(x, lengths=[2, 3], per="pooled")  # steps 0, 2, 10, 10, 10
    np.testing.assert_allclose(pooled["range"], [10.0])
    np.testing.assert_allclose(pooled["var"], [np.var([0, 2, 10, 10, 10])])
    with pytest.raises(MisrewardError, match="spread mode"):
        feature_spread(x, per="median")
    with pytest.raises(MisrewardError, match="NaN"):
        feature_spread(np.array([[np.inf]]))


def test_spread_figure_and_scatter_report_the_numbers():
    table = {"train": feature_spread(np.array([[0.0, 1.0], [1.0, 3.0]])), "pref": feature_spread(np.array([[0.0, 0.0], [4.0, 0.0]]))}
    fig = spread_figure(table, ["u", "v"], "range")
    texts = sorted(t.get_text() for t in fig.axes[0].texts)
    assert texts == ["0", "1", "2", "4"]
    rng = np.random.default_rng(0)
    f = rng.normal(size=(6, 20, 2))
    r = 2 * f[..., 0] + 0.1 * rng.normal(size=(6, 20))
    fig, rho = scatter_figure(f, r, 0, "u", source=np.linspace(0, 1, 6))
    expected = np.corrcoef(f[..., 0].ravel(), r.ravel())[0, 1]
    assert rho == pytest.approx(expected, abs=1e-9) and rho > 0.99
    assert f"{rho:+.2f}" in fig.axes[0].get_title()
    corr = feature_correlations(f, r)
    assert corr[0] == pytest.approx(expected, abs=1e-9) and abs(corr[1]) < 0.3


def test_off_support_counts_the_steps_outside_the_reference_range_per_feature():
    ref = np.array([[[0.0, -1.0], [1.0, 1.0], [50.0, 50.0]]])  # the last step is padding: not part of the range
    x = np.array([[[0.5, 0.0], [2.0, 0.0], [0.5, 1.5], [-0.1, -1.0]],
                  [[9.0, 9.0], [9.0, 9.0], [9.0, 9.0], [9.0, 9.0]]])  # the second trajectory is all padding
    off = off_support(ref, [2], x, [4, 0])
    assert off.shape == (4, 2)
    np.testing.assert_array_equal(off, [[False, False], [True, False], [False, True], [True, False]])
    np.testing.assert_allclose(off.mean(0), [0.5, 0.25])
    assert not off_support(ref, [2], ref[:, :2]).any()  # the data itself is on its support
    with pytest.raises(MisrewardError, match="3 columns but the reference has 2"):
        off_support(ref, [2], np.zeros((1, 2, 3)))
