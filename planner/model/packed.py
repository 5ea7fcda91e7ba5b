"""A ``casadi.Function`` called through one packed input and one packed output buffer.

Calling a CasADi Function from Python with several NumPy arguments costs far more than its
arithmetic (each argument is converted to a DM, each output back: 85–143 µs a call for
15–28 µs of arithmetic, issue 11). :class:`PackedFunction` builds, once, a wrapper Function
of the *same* expressions taking all inputs as one dense vector and giving all outputs as
one dense vector, binds two preallocated NumPy arrays to it (CasADi's ``Function.buffer``:
no conversion at all per call) and unpacks the result into views. Nothing of the physics is
copied: the wrapper is the original Function applied to its own symbolic inputs, so its
results are those of the original (the tests compare them on random states).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


class PackedFunction:
    """``PackedFunction(fn)(*args)`` evaluates ``fn`` at ``args`` (floats or array-likes
    of the inputs' sizes, matrices column-major) and returns its outputs as a list: a
    1x1 output as a ``float``, a column vector as a 1-D array, a matrix as a 2-D array
    (sparse outputs densified). The arrays are fresh for every call (one copy of the
    packed output), so results may be kept across calls."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        sym: list[Any] = list(fn.sx_in() if fn.is_a("SXFunction") else fn.mx_in())
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"{fn.name()}: input {i} is not dense")
        outs = fn.call(sym)
        x = ca.vertcat(*[ca.vec(s) for s in sym])
        y = ca.vertcat(*[ca.vec(ca.densify(o)) for o in outs])
        self.packed = ca.Function(fn.name() + "_packed", [x], [y])
        self._in_slices: list[slice] = []
        off = 0
        for i in range(fn.n_in()):
            n = fn.numel_in(i)
            self._in_slices.append(slice(off, off + n))
            off += n
        self.n_in = off
        self._out_layout: list[tuple[int, int, int, int]] = []
        off = 0
        for i in range(fn.n_out()):
            r, c = fn.size1_out(i), fn.size2_out(i)
            self._out_layout.append((off, off + r * c, r, c))
            off += r * c
        self.n_out = off
        self._x = np.zeros(self.n_in)
        self._y = np.zeros(self.n_out)
        self._eval: Any = None
        self._buffer: Any = None
        if hasattr(self.packed, "buffer"):    # CasADi >= 3.6: evaluate on the bound arrays
            buf, ev = self.packed.buffer()
            self._buffer = buf                 # the buffer must outlive its evaluator
            # (the stubs ask for a size: CasADi's typemap takes it from the memoryview)
            buf.set_arg(0, memoryview(self._x))  # type: ignore[call-arg, arg-type]
            buf.set_res(0, memoryview(self._y))  # type: ignore[call-arg, arg-type]
            self._eval = ev
        # else (older CasADi): one DM in, one DM out per call

    def __call__(self, *args) -> list:
        if len(args) != len(self._in_slices):
            raise TypeError(f"{self.fn.name()}: {len(self._in_slices)} inputs, {len(args)} given")
        x = self._x
        for sl, a in zip(self._in_slices, args):
            if isinstance(a, np.ndarray) and a.ndim > 1:
                a = a.ravel(order="F")
            x[sl] = a
        return self.evaluate()

    def bind(self, *rest):
        """Inputs ``1, 2, ...`` written now, once; returns ``f(x0)``, which writes input 0
        and evaluates (a Newton iteration's residual and Jacobian: only the unknowns
        change). Valid until this PackedFunction is called or bound again."""
        if len(rest) != len(self._in_slices) - 1:
            raise TypeError(f"{self.fn.name()}: {len(self._in_slices) - 1} inputs to bind, "
                            f"{len(rest)} given")
        x = self._x
        for sl, a in zip(self._in_slices[1:], rest):
            if isinstance(a, np.ndarray) and a.ndim > 1:
                a = a.ravel(order="F")
            x[sl] = a
        first = self._in_slices[0]
        evaluate = self.evaluate

        def call(x0) -> list:
            x[first] = x0
            return evaluate()

        return call

    def evaluate(self) -> list:
        """Evaluate at the present packed input."""
        if self._eval is not None:
            self._eval()
            y = self._y.copy()
        else:
            y = np.asarray(self.packed(self._x), float).ravel()
        return self._unpack(y)

    def _unpack(self, y: np.ndarray) -> list:
        res: list = []
        for a, b, r, c in self._out_layout:
            if r * c == 1:
                res.append(float(y[a]))
            elif c == 1:
                res.append(y[a:b])
            else:
                res.append(y[a:b].reshape((r, c), order="F"))
        return res
