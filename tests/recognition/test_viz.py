import numpy as np
import pytest

from dkpos.viz.recognition import plot_confusion, plot_test_predictions, plot_training_mse


def test_figure10_lines_are_the_given_curves(tmp_path):
    tr = np.geomspace(1, 1e-6, 30)
    te = tr * 3
    fig = plot_training_mse(tr, te, goal=1e-7, best_epoch=29, path=tmp_path / "f10.png")
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["Train"].get_ydata(), tr)
    np.testing.assert_array_equal(lines["Test"].get_ydata(), te)
    assert lines["Train"].get_color() == "tab:blue" and lines["Test"].get_color() == "tab:red"
    assert lines["Goal"].get_linestyle() == ":" and lines["Goal"].get_ydata()[0] == 1e-7
    assert (tmp_path / "f10.png").stat().st_size > 1000


def test_figure11_points_are_predictions_and_truth():
    pred = np.array([0.11, 0.19, 0.95, 0.3])
    act = np.array([0.1, 0.2, 1.0, 0.1])
    fig = plot_test_predictions(pred, act)
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    np.testing.assert_array_equal(lines["Network prediction"].get_ydata(), pred)
    np.testing.assert_array_equal(lines["Actual class"].get_ydata(), act)
    np.testing.assert_array_equal(lines["Actual class"].get_xdata(), [1, 2, 3, 4])
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()] == ["0.1 (cylinder)", "0.2 (box)", "1 (sphere)"]


def test_bad_input():
    with pytest.raises(ValueError, match="train_mse"):
        plot_training_mse([])
    with pytest.raises(ValueError, match="test_mse"):
        plot_training_mse([1.0, 0.5], [1.0])
    with pytest.raises(ValueError, match="predicted, actual"):
        plot_test_predictions([0.1, 0.2], [0.1])
    with pytest.raises(ValueError, match="class_names"):
        plot_test_predictions([0.1], [0.1], class_values=(0.1, 0.2), class_names=("a",))


def test_confusion_plot_shows_the_counts(tmp_path):
    cm = np.array([[59, 1, 0], [0, 20, 0], [0, 2, 18]])
    fig = plot_confusion(cm, path=tmp_path / "cm.png")
    ax = fig.axes[0]
    np.testing.assert_array_equal(ax.get_images()[0].get_array(), cm)
    assert sorted(t.get_text() for t in ax.texts) == sorted(str(v) for v in cm.ravel())
    assert [t.get_text() for t in ax.get_xticklabels()] == ["cylinder", "box", "sphere"]
    assert (tmp_path / "cm.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="confusion"):
        plot_confusion(np.zeros((2, 2)))
