"""Math namespaces for step functions written once and run three ways.

A step function takes ``ops`` and uses only ``ops.exp``, ``ops.where``, ``ops.all_of`` and
friends, so the same code runs on Python floats (a plain reference loop, online use), on
numpy arrays (vectorised pre-computation) and on CasADi symbols (compiled batch runs and
generated C).
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import shutil

import casadi as ca
import numpy as np

from .compile_cache import build_library


class PythonMath:
    """Scalar float math for the plain reference loop and online stepping."""

    exp = staticmethod(math.exp)
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    tanh = staticmethod(math.tanh)
    floor = staticmethod(math.floor)
    fmax = staticmethod(max)
    fmin = staticmethod(min)
    fabs = staticmethod(abs)

    @staticmethod
    def where(condition, if_true, if_false):
        return if_true if condition else if_false

    @staticmethod
    def all_of(*conditions):
        return all(conditions)

    @staticmethod
    def any_of(*conditions):
        return any(conditions)

    @staticmethod
    def negate(condition):
        return not condition

    @staticmethod
    def sign(value):
        return float((value > 0) - (value < 0))


class NumpyMath:
    """Element-wise array math, for the kinematics of a whole motion at once."""

    exp = staticmethod(np.exp)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    tanh = staticmethod(np.tanh)
    floor = staticmethod(np.floor)
    fmax = staticmethod(np.fmax)
    fmin = staticmethod(np.fmin)
    fabs = staticmethod(np.abs)
    sign = staticmethod(np.sign)
    where = staticmethod(np.where)
    negate = staticmethod(np.logical_not)

    @staticmethod
    def all_of(*conditions):
        return functools.reduce(np.logical_and, conditions)

    @staticmethod
    def any_of(*conditions):
        return functools.reduce(np.logical_or, conditions)


class CasadiMath:
    """The same operations on CasADi symbols."""

    exp = staticmethod(ca.exp)
    sin = staticmethod(ca.sin)
    cos = staticmethod(ca.cos)
    tanh = staticmethod(ca.tanh)
    floor = staticmethod(ca.floor)
    fmax = staticmethod(ca.fmax)
    fmin = staticmethod(ca.fmin)
    fabs = staticmethod(ca.fabs)
    sign = staticmethod(ca.sign)
    negate = staticmethod(ca.logic_not)

    @staticmethod
    def where(condition, if_true, if_false):
        return ca.if_else(condition, if_true, if_false)

    @staticmethod
    def all_of(*conditions):
        return functools.reduce(ca.logic_and, conditions)

    @staticmethod
    def any_of(*conditions):
        return functools.reduce(ca.logic_or, conditions)



class RolledStep:
    """Run a CasADi step ``f(state, inputs) -> (state, outputs)`` over many samples.

    The step is rolled over chunks of ``chunk`` samples (``mapaccum``) and called through
    zero-copy buffers, so a long run costs one call per chunk. With ``compiled=True`` the
    rolled chunk is generated as C and built with the system C compiler (cached per user by
    the hash of its source, :mod:`kernel.compile_cache`); without a compiler it falls back to CasADi's virtual machine, and
    :attr:`compiled` says which one runs.
    """

    def __init__(self, step: ca.Function, chunk: int = 1000, *, compiled: bool = False):
        self.chunk = chunk
        self.state_size = step.size1_in(0)
        self.outputs_size = step.size1_out(1)
        rolled = step.mapaccum(f"{step.name()}_chunk", chunk)
        self.compiled = False
        if compiled:
            built = _compile(rolled)
            if built is not None:
                rolled, self.compiled = built, True
        self._function = rolled  # keeps the buffers' function alive
        self._buffer, self._run = rolled.buffer()

    def run(self, state, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outputs (one row per output, one column per sample) and the final state.

        ``inputs`` has one row per input and one column per sample.
        """
        samples = inputs.shape[1]
        chunks = -(-samples // self.chunk)
        # CasADi is column-major: these arrays hold one row per sample.
        padded = np.repeat(inputs[:, -1:].T, chunks * self.chunk, axis=0)
        padded[:samples] = inputs.T
        outputs = np.empty((chunks * self.chunk, self.outputs_size))
        states = np.empty((self.chunk, self.state_size))
        state = np.array(state, dtype=float)
        final = state
        for index in range(chunks):
            window = slice(index * self.chunk, (index + 1) * self.chunk)
            start = np.ascontiguousarray(state)
            self._buffer.set_arg(0, memoryview(start))
            self._buffer.set_arg(1, memoryview(padded[window]))
            self._buffer.set_res(0, memoryview(states))
            self._buffer.set_res(1, memoryview(outputs[window]))
            self._run()
            state = states[-1].copy()
            filled = min(samples - index * self.chunk, self.chunk)
            final = states[filled - 1].copy()
        return outputs[:samples].T, final


def piecewise_linear(x, knots, values, ops):
    """Linear interpolation through ``(knots, values)``, clamped at both ends.

    Written as a sum of ramps, so it is a plain expression for every math namespace:
    y = y0 + s0·(xc − x0) + Σ_k (s_k − s_{k−1})·max(xc − x_k, 0), xc = clip(x, x0, xN).
    """
    knots = np.asarray(knots, dtype=float)
    values = np.asarray(values, dtype=float)
    slopes = np.diff(values) / np.diff(knots)
    clipped = ops.fmin(ops.fmax(x, float(knots[0])), float(knots[-1]))
    result = float(values[0]) + float(slopes[0]) * (clipped - float(knots[0]))
    for knot, change in zip(knots[1:-1], np.diff(slopes)):
        if change != 0.0:
            result = result + float(change) * ops.fmax(clipped - float(knot), 0.0)
    return result


def generated_c(function: ca.Function) -> tuple[str, str]:
    """CasADi's C for ``function`` and the library's file stem: the function's name and a hash of the code."""
    source = ca.CodeGenerator(f"{function.name()}.c", {"with_header": False})
    source.add(function)
    code = source.dump()
    return f"{function.name()}_{hashlib.sha256(code.encode()).hexdigest()[:16]}", code


def _compile(function: ca.Function) -> ca.Function | None:
    """``function`` as a shared library built from CasADi's generated C, or None if no compiler.

    The library comes from the per-user compile cache (:mod:`kernel.compile_cache`).
    """
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None:
        return None
    library = build_library(compiler, *generated_c(function))
    if library is None:
        return None
    return ca.external(function.name(), str(library))
