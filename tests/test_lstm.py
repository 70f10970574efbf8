import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnae import lstm


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def numpy_lstm(weights, biases, xs, hidden):
    """Float64 reference: the textbook stacked LSTM with gates i, f, g, o."""
    layers = len(weights)
    h = np.zeros((layers, hidden))
    c = np.zeros((layers, hidden))
    outs = []
    for x in xs:
        for l in range(layers):
            z = np.concatenate([x, h[l]]) @ weights[l] + biases[l]
            i, f, g, o = z[:hidden], z[hidden:2 * hidden], z[2 * hidden:3 * hidden], z[3 * hidden:]
            c[l] = _sigmoid(f) * c[l] + _sigmoid(i) * np.tanh(g)
            h[l] = _sigmoid(o) * np.tanh(c[l])
            x = h[l]
        outs.append(x.copy())
    return np.array(outs), h, c


@pytest.mark.parametrize("seed", [0, 1])
def test_stacked_lstm_matches_float64_numpy(seed):
    rng = np.random.default_rng(seed)
    in_size, hidden, layers, steps = 5, 7, 3, 12
    params = lstm.init(jax.random.PRNGKey(seed), in_size, hidden, layers)
    # fresh random weights and biases, not the initialiser's
    params = lstm.LSTMParams(tuple(
        lstm.CellParams(jnp.asarray(rng.normal(size=p.weight.shape), jnp.float32),
                        jnp.asarray(rng.normal(size=p.bias.shape), jnp.float32)) for p in params.layers))
    xs = rng.normal(size=(steps, in_size))

    def body(carry, x):
        return lstm.step(params, carry, x)

    carry, outs = jax.lax.scan(body, lstm.zero_carry(params), jnp.asarray(xs, jnp.float32))
    ref_out, ref_h, ref_c = numpy_lstm([np.float64(p.weight) for p in params.layers],
                                       [np.float64(p.bias) for p in params.layers], xs, hidden)
    np.testing.assert_allclose(outs, ref_out, atol=2e-5)
    np.testing.assert_allclose(carry.h, ref_h, atol=2e-5)
    np.testing.assert_allclose(carry.c, ref_c, atol=2e-5)
    # a reference with the forget and input gates swapped must not match
    swapped = [np.concatenate([w[:, hidden:2 * hidden], w[:, :hidden], w[:, 2 * hidden:]], axis=1)
               for w in [np.float64(p.weight) for p in params.layers]]
    wrong, _, _ = numpy_lstm(swapped, [np.float64(p.bias) for p in params.layers], xs, hidden)
    assert not np.allclose(outs, wrong, atol=1e-3)


def test_forget_bias_is_one_and_shapes():
    params = lstm.init(jax.random.PRNGKey(0), 9, 16, 2)
    assert params.layers[0].weight.shape == (25, 64) and params.layers[1].weight.shape == (32, 64)
    np.testing.assert_array_equal(params.layers[0].bias[16:32], 1.0)
    np.testing.assert_array_equal(params.layers[0].bias[:16], 0.0)
