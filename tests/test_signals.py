import numpy as np
import pytest

from ehafdi import ConfigError, SignalSet


def make(runs=3, n=10):
    v = np.arange(runs * 2 * n, dtype=float).reshape(runs, 2, n)
    return SignalSet(("a", "b"), v, dt=1e-3, t0=0.0)


def test_views_and_shape():
    s = make()
    assert s.batched and s.n_runs == 3 and s.n_samples == 10
    np.testing.assert_array_equal(s["b"], s.values[:, 1, :])
    assert not s["a"].flags.writeable
    assert list(s) == ["a", "b"] and "a" in s and "c" not in s


def test_window_half_open():
    s = SignalSet(("a",), np.zeros((1, 12000)), dt=1e-3)
    w = s.window(8.0, 12.0)
    assert (w.start, w.stop) == (8000, 12000)


def test_select_stack_merge():
    s = make()
    assert s.select(["b"]).names == ("b",)
    st = SignalSet.stack([s, s.run(0)])
    assert st.n_runs == 4
    np.testing.assert_array_equal(st.values[3], s.values[0])
    m = SignalSet.merge([s.select(["a"]), SignalSet(("c",), s.values[:, :1], 1e-3)])
    assert m.names == ("a", "c")


@pytest.mark.parametrize(
    "names, shape, dt",
    [
        (("a",), (5,), 1e-3),
        (("a", "b"), (1, 5), 1e-3),
        (("a", "a"), (2, 5), 1e-3),
        (("a",), (1, 5), 0.0),
    ],
)
def test_bad_input(names, shape, dt):
    with pytest.raises(ConfigError):
        SignalSet(names, np.zeros(shape), dt)


def test_unknown_signal_names_known():
    with pytest.raises(KeyError, match="signals are"):
        make()["zz"]
