"""The agent network in the compiled kernel (numba): its dense layers as BLAS matrix products on
one float32 buffer of weights, the argmax action of the policy head's logits, and the packing
of an ``AgentNet``'s linear layers into that buffer (``network_weights``: the layout the frame
kernel ``agent.kernel.agent_frame`` reads, in ``AgentNet.kernel_layers`` order). Compiled into
that kernel; ``scripts/setup.sh``'s ``kfiles`` lists this file (numba's cache does not notice a
change in a callee's module).
"""

from __future__ import annotations

import weakref

import numpy as np
from numba import njit

from trackagent.agent.actions import STEP_VALUES

__all__ = ["argmax_classes", "dense_layer", "network_weights"]

_VALUES = np.asarray(STEP_VALUES, dtype=np.float32)
_F32 = np.float32


# -- the layers -----------------------------------------------------------------------------------

@njit(cache=True)
def _dense(x, Wt, b, relu):
    """x (N, I) @ Wt (I, O) + b, ReLU or not (the product through BLAS: 5-10x faster than loops
    here; ``run_agent`` keeps BLAS to the caller's thread count)."""
    y = x @ Wt
    for i in range(y.shape[0]):
        for j in range(y.shape[1]):
            v = y[i, j] + b[j]
            y[i, j] = max(v, _F32(0.0)) if relu else v
    return y


@njit(cache=True)
def dense_layer(x, weights, layout, k, relu):
    """Dense layer k of the buffer: ``layout[k]`` = (offset, inputs, outputs); the weights
    transposed (inputs, outputs), then the bias."""
    o, I, O = layout[k, 0], layout[k, 1], layout[k, 2]
    return _dense(x, weights[o:o + I * O].reshape(I, O), weights[o + I * O:o + I * O + O], relu)


@njit(cache=True)
def argmax_classes(logits):
    """(33,) logits -> (3,) argmax class per axis, as signed step values."""
    C = _VALUES.shape[0]
    out = np.empty(3, dtype=np.float32)
    for a in range(3):
        best = 0
        for k in range(1, C):
            if logits[a * C + k] > logits[a * C + best]:
                best = k
        out[a] = _VALUES[best]
    return out


# -- the weights' layout --------------------------------------------------------------------------

def _t(x) -> np.ndarray:
    return np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)


def _linear(layer) -> tuple[np.ndarray, np.ndarray]:
    return _t(layer.weight.T), _t(layer.bias)


_PACKED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def network_weights(net) -> tuple[np.ndarray, np.ndarray]:
    """The dense layers of an ``AgentNet`` as ``agent_frame`` takes them: one float32 buffer of
    each layer's transposed weights and bias, and the (L, 3) layout (offset, inputs, outputs);
    one compiled kernel serves every network shape. Packed again whenever a parameter changed
    (torch's version counters: an optimiser step, ``load_state_dict``), so a network that is
    still training is always current; packing took 3.3 ms a frame before it was kept."""
    key = tuple((id(p), p._version) for p in net.parameters())
    kept = _PACKED.get(net)
    if kept is not None and kept[0] == key:
        return kept[1]
    _PACKED[net] = (key, packed := _pack(net))
    return packed


def _pack(net) -> tuple[np.ndarray, np.ndarray]:
    """The network's linear layers (``AgentNet.kernel_layers``, in that order) as one float32
    buffer and an (L, 3) layout of (offset, rows, columns); the segmentation head's first layer
    as two products, one on a point's first-layer features and one on the pooled state."""
    F0 = net.config.widths[0]
    mats = []
    for layer in net.kernel_layers():
        w, b = _linear(layer)
        if layer is net.seg.fc1:
            mats += [(w[:F0], np.zeros_like(b)), (w[F0:], b)]
        else:
            mats.append((w, b))
    layout, chunks, offset = [], [], 0
    for w, b in mats:
        layout.append((offset, w.shape[0], w.shape[1]))
        chunks += [w.ravel(), b]
        offset += w.size + b.size
    return np.concatenate(chunks).astype(np.float32), np.asarray(layout, dtype=np.int64)
