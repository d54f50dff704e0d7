"""CasADi Functions evaluated at many points at once.

``evaluate(fun, K, *args)`` returns what ``np.asarray`` of every output of ``fun.map(K)(*args)`` would: an
output of shape (a, b) as an (a, K b) array, column block k the value at point k. It never builds a map of
size K (building one costs O(K), 0.6 s at K = 4e5) and never converts a DM (1 s there): the points go in
chunks of ``CHUNK`` through a call buffer of one cached map, so the cost is O(K) with a small constant.
Thread-safe: every thread has its own buffers.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import casadi as ca
import numpy as np

CHUNK = 2048          # points per call of the cached map
_KEPT = 64            # mapped Functions kept, least recently used dropped first
_MAPS: OrderedDict[tuple, tuple[ca.Function, ca.Function]] = OrderedDict()
_LOCK = threading.Lock()
_LOCAL = threading.local()


def _mapped(fun: ca.Function, size: int) -> ca.Function:
    key = (id(fun), size)
    with _LOCK:
        entry = _MAPS.get(key)
        if entry is None or entry[0] is not fun:
            entry = _MAPS[key] = (fun, fun.map(size))
            while len(_MAPS) > _KEPT:
                _MAPS.popitem(last=False)
        _MAPS.move_to_end(key)
    return entry[1]


def _buffer(mapped: ca.Function):
    buffers = _LOCAL.__dict__.setdefault("buffers", {})
    entry = buffers.get(id(mapped))
    if entry is None or entry[0] is not mapped:
        entry = buffers[id(mapped)] = (mapped, *mapped.buffer())
        if len(buffers) > _KEPT:
            buffers.pop(next(iter(buffers)))
    return entry[1], entry[2]


def evaluate(fun: ca.Function, K: int, *args) -> list[np.ndarray]:
    """The outputs of ``fun.map(K)(*args)`` as float arrays (rows, K cols) (see the module doc).

    An argument is per point when it has K times the input's columns, else it is shared by every point
    (as CasADi's map broadcasts it); numbers, 1-D arrays (columns) and DM are accepted as in a call.
    """
    K = int(K)
    shapes_in = [fun.size_in(i) for i in range(fun.n_in())]
    shapes_out = [fun.size_out(i) for i in range(fun.n_out())]
    dense = all(fun.sparsity_in(i).is_dense() for i in range(fun.n_in())) and all(
        fun.sparsity_out(i).is_dense() for i in range(fun.n_out()))
    if not dense or K < 1:
        return [np.asarray(o, dtype=float) for o in _as_list(fun.map(max(K, 1))(*args))]
    columns = []   # per input: (K cols, rows) C-ordered point data, or the shared (cols, rows) block
    for arg, (rows, cols) in zip(args, shapes_in, strict=True):
        a = np.asarray(ca.DM(arg) if isinstance(arg, (ca.DM, ca.SX, ca.MX)) else arg, dtype=float)
        a = a.reshape(-1, 1) if a.ndim < 2 else a
        if a.size == rows * cols * K and K > 1 and (a.shape == (rows, cols * K) or rows * cols == 1):
            columns.append((True, np.ascontiguousarray(a.reshape(rows, cols * K).T)))
        elif a.size == rows * cols:
            columns.append((False, np.ascontiguousarray(a.reshape(rows, cols).T)))
        else:
            raise ValueError(f"argument of shape {a.shape} fits neither {rows} x {cols} nor {K} points of it")
    outs = [np.empty((K * cols, rows)) for rows, cols in shapes_out]
    for start in range(0, K, CHUNK):
        size = min(CHUNK, K - start)
        mapped = _mapped(fun, size)
        buf, trigger = _buffer(mapped)
        kept = []
        for i, ((per_point, data), (_, cols)) in enumerate(zip(columns, shapes_in, strict=True)):
            block = (np.ascontiguousarray(data[start * cols:(start + size) * cols]) if per_point else
                     np.ascontiguousarray(np.broadcast_to(data[None], (size,) + data.shape).reshape(size * cols, -1)))
            kept.append(block)
            buf.set_arg(i, memoryview(block.reshape(-1)))
        views = []
        for i, (out, (_, cols)) in enumerate(zip(outs, shapes_out, strict=True)):
            view = out[start * cols:(start + size) * cols]
            views.append(view)
            buf.set_res(i, memoryview(view.reshape(-1)))
        trigger()
    return [out.T for out in outs]


def _as_list(result) -> list:
    return list(result) if isinstance(result, (list, tuple)) else [result]
