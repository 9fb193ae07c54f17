"""The network learners' perceptron in numpy: weights, forward pass, backpropagation and Adam.

Why numpy and not JAX/flax/optax (measured on this machine, docs/fleets.md): the network is a
two-hidden-layer perceptron of ~30 k weights, whose forward pass the companion must run in numpy
anyway; JAX + flax + optax install as 858 MB of CPU wheels in 58 s, and every jit compile costs
seconds, for matrix products that numpy's BLAS does in microseconds.

Weights are a flat list ``[W0, b0, W1, b1, ...]`` (``W`` [in, out]), ReLU between layers, the last
layer linear: the layout of ``companion.core.network_policy`` and of the engine's compiled twin.
"""

from __future__ import annotations

import itertools

import numpy as np


def init_weights(sizes, rng: np.random.Generator) -> list[np.ndarray]:
    """He-uniform weights, zero biases."""
    out = []
    for d_in, d_out in itertools.pairwise(sizes):
        lim = np.sqrt(6.0 / d_in)
        out += [rng.uniform(-lim, lim, size=(d_in, d_out)), np.zeros(d_out)]
    return out


def forward_all(weights, x):
    """Activations of every layer (for backprop); the last is the output."""
    acts = [x]
    h = x
    n_layers = len(weights) // 2
    for li in range(n_layers):
        h = h @ weights[2 * li] + weights[2 * li + 1]
        if li < n_layers - 1:
            h = np.maximum(h, 0.0)
        acts.append(h)
    return acts


def backprop(weights, acts, d_out) -> list[np.ndarray]:
    """The gradient of ``sum(output * d_out)`` with respect to every weight, from ``forward_all``'s
    activations."""
    grads = [None] * len(weights)
    g = d_out
    n_layers = len(weights) // 2
    for li in range(n_layers - 1, -1, -1):
        grads[2 * li] = acts[li].T @ g
        grads[2 * li + 1] = g.sum(axis=0)
        if li > 0:
            g = (g @ weights[2 * li].T) * (acts[li] > 0.0)
    return grads


class Adam:
    def __init__(self, weights, lr):
        self.lr = lr
        self.m = [np.zeros_like(w) for w in weights]
        self.v = [np.zeros_like(w) for w in weights]
        self.t = 0

    def step(self, weights, grads, b1=0.9, b2=0.999, eps=1e-8):
        self.t += 1
        c1 = 1.0 - b1**self.t
        c2 = 1.0 - b2**self.t
        for w, g, m, v in zip(weights, grads, self.m, self.v, strict=True):
            m *= b1
            m += (1.0 - b1) * g
            v *= b2
            v += (1.0 - b2) * g * g
            w -= self.lr * (m / c1) / (np.sqrt(v / c2) + eps)


def clipped_adam_step(opt: Adam, weights, grads, clip: float) -> None:
    """One Adam step with the global gradient norm clipped at ``clip``."""
    norm = np.sqrt(sum(float((g * g).sum()) for g in grads))
    if norm > clip:
        grads = [g * (clip / norm) for g in grads]
    opt.step(weights, grads)
