"""
The acting step's reuse of LSTM input projections that recur exactly: exact work savers, no approximation.

While acting, the first LSTM layer spends most of a step on its input projection ``W_ih x + b_ih`` (for the paper's
network, 3648 inputs × 2048 gates: 7.5 M multiply-adds, 30 MB of weights read for one env). Two kinds of input recur
exactly, so their projection is computed once and looked up afterwards:

* a blank (all-zero) observation, as flickering envs give half of the time: its features are a constant, so the
  input ``[features(blank) | embed(a_{t-1})]`` is one of ``n_actions`` vectors (one vector for DRQN);
* the previous action alone, the input of DDRQN's action stream at every step.

A cached row is the plain path's own result for that input (the same ``F.linear`` call on the same one-row input),
so with one env the cached step is bit for bit the uncached one (tested). With several envs the rows that are not
looked up are projected as a smaller batch, and a matrix product's rounding depends on the batch size (CPU BLAS picks
its kernel by shape), so values agree to float32 rounding instead: the same order of difference as between acting
with 4 envs and with 8 on the plain path.

The rows are dropped whenever a parameter they depend on changes: each step compares every such parameter's storage
address and version counter (bumped by optimizer steps, ``load_state_dict``, ``copy_`` and any in-place write under
``no_grad``) with those the rows were computed from. A write through ``param.data`` bypasses the version counter (as
SB3's ``polyak_update`` does, on the *target* network, which never acts); after writing the online network that way,
call :meth:`InputProjectionCache.clear` (``model.q_net.acting_cache.clear()``).
"""

from collections.abc import Callable, Iterable
from functools import partial
from typing import cast

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_adrqn.common.type_aliases import TorchRNNStates

#: A cached row's key: (stream, previous action); the action is -1 where the input does not depend on it (DRQN).
RowKey = tuple[int, int]


class InputProjectionCache:
    """
    Memoised first-layer input projections of recurring acting inputs, valid for one version of the parameters.

    :param parameters: Called at every lookup: the parameters the rows depend on (feature extractor, first-layer input
        weights), read afresh so that replaced parameters are seen too.
    """

    def __init__(self, parameters: Callable[[], Iterable[nn.Parameter]]) -> None:
        self._parameters = parameters
        self._rows: dict[RowKey, th.Tensor] = {}
        self._stamp: tuple[tuple[int, int], ...] = ()
        #: Lookups answered from the cache and rows computed, since the last :meth:`clear` (for tests and profiling).
        self.hits = 0
        self.misses = 0

    def clear(self) -> None:
        """Drop every row (the next lookups compute them again)."""
        self._rows.clear()
        self._stamp = ()
        self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._rows)

    def refresh(self) -> None:
        """Drop the rows if a parameter they depend on was replaced, moved or written since they were computed."""
        stamp = tuple((p.data_ptr(), p._version) for p in self._parameters())
        if stamp != self._stamp:
            self._rows.clear()
            self._stamp = stamp

    def row(self, key: RowKey, compute: Callable[[], th.Tensor]) -> th.Tensor:
        """
        The projection ``[1, 4 * hidden]`` for ``key``, from the cache or from ``compute()`` (then kept). Call
        :meth:`refresh` once per step before the lookups.
        """
        cached = self._rows.get(key)
        if cached is not None:
            self.hits += 1
            return cached
        self.misses += 1
        value = compute()
        self._rows[key] = value
        return value

    def rows(self, stream: int, keys: th.Tensor, compute: Callable[[int], th.Tensor]) -> th.Tensor:
        """
        The projections ``[N, 4 * hidden]`` of ``N`` rows of ``stream`` with these keys (``[N]``, the previous actions
        or -1), one lookup per distinct key; ``compute(i)`` projects the input of row ``i``.
        """
        if keys.shape[0] == 1:
            return self.row((stream, int(keys[0])), partial(compute, 0))
        distinct, inverse = th.unique(keys, return_inverse=True)
        found = [self.row((stream, int(key)), partial(compute, int((keys == key).nonzero()[0, 0]))) for key in distinct]
        return th.cat(found)[inverse]


def lstm_weight(lstm: nn.LSTM, name: str) -> th.Tensor:
    """One of ``lstm``'s weights or biases by name (torch's stubs type registered parameters as ``Tensor | Module``)."""
    return cast(th.Tensor, getattr(lstm, name))


def input_projection(lstm: nn.LSTM, features: th.Tensor) -> th.Tensor:
    """The first layer's input projection ``W_ih x + b_ih`` of ``features`` ``[B, F]``: the product ``th.lstm_cell``
    computes inside (``at::linear``)."""
    return F.linear(features, lstm_weight(lstm, "weight_ih_l0"), lstm_weight(lstm, "bias_ih_l0") if lstm.bias else None)


def layer_weights(lstm: nn.LSTM, layer: int) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, th.Tensor | None]:
    """``(w_ih, w_hh, b_ih, b_hh)`` of one layer of ``lstm``, in ``th.lstm_cell``'s order (biases ``None`` without)."""
    biases = (lstm_weight(lstm, f"bias_ih_l{layer}"), lstm_weight(lstm, f"bias_hh_l{layer}")) if lstm.bias else (None, None)
    return lstm_weight(lstm, f"weight_ih_l{layer}"), lstm_weight(lstm, f"weight_hh_l{layer}"), *biases


def upper_layers_step(
    lstm: nn.LSTM, first: tuple[th.Tensor, th.Tensor], state: TorchRNNStates
) -> tuple[th.Tensor, TorchRNNStates]:
    """
    The rest of one time step of ``lstm`` once its first layer has stepped: the layers above through
    ``th.lstm_cell``, each on the output of the one below.

    :param first: The first layer's new ``(h, c)``, each ``[B, H]``.
    :param state: The state before the step, ``(h, c)``, each ``(n_layers, B, H)``.
    :return: The top layer's output ``[B, H]`` and the new state.
    """
    h, c = state
    layer_h, layer_c = first
    hs, cs = [layer_h], [layer_c]
    for layer in range(1, lstm.num_layers):
        layer_h, layer_c = th.lstm_cell(layer_h, (h[layer], c[layer]), *layer_weights(lstm, layer))
        hs.append(layer_h)
        cs.append(layer_c)
    return layer_h, (th.stack(hs), th.stack(cs))


def step_from_projection(lstm: nn.LSTM, projection: th.Tensor, state: TorchRNNStates) -> tuple[th.Tensor, TorchRNNStates]:
    """
    One time step of ``lstm`` given its first layer's input projection ``[B, 4H]``: the first layer through
    :func:`first_layer_step`, the layers above as the uncached acting step does (:func:`upper_layers_step`).

    :param state: ``(h, c)``, each ``(n_layers, B, H)``.
    :return: The top layer's output ``[B, H]`` and the new state.
    """
    h, c = state
    return upper_layers_step(lstm, first_layer_step(lstm, projection, (h[0], c[0])), state)


def first_layer_step(lstm: nn.LSTM, projection: th.Tensor, state: TorchRNNStates) -> tuple[th.Tensor, th.Tensor]:
    """
    One step of the first LSTM layer from its input projection ``[B, 4H]``, with ``th.lstm_cell``'s CPU arithmetic
    in its order (PyTorch's ``LSTMCell``: ``linear_hh(h).add_(projection)``, gates in the order i, f, g, o,
    ``c' = f * c + i * g``, ``h' = o * tanh(c')``), so that the result is bit for bit ``th.lstm_cell``'s (tested).

    :param state: The layer's ``(h, c)``, each ``[B, H]``.
    :return: The layer's new ``(h, c)``.
    """
    h, c = state
    bias = lstm_weight(lstm, "bias_hh_l0") if lstm.bias else None
    gates = F.linear(h, lstm_weight(lstm, "weight_hh_l0"), bias).add_(projection)
    in_gate, forget_gate, cell_gate, out_gate = gates.chunk(4, 1)
    in_gate, forget_gate, out_gate = in_gate.sigmoid(), forget_gate.sigmoid(), out_gate.sigmoid()
    cell_gate = cell_gate.tanh()
    c_new = (forget_gate * c).add_(in_gate * cell_gate)
    return out_gate * c_new.tanh(), c_new
