"""Python callables of a run's inputs, called from the compiled step march.

A throttle ``f(t)``, a load ``tau_L(t, omega)`` or a spark ``f(t, omega, P_man)`` given as a
Python callable is not a table the kernels can read, so the step march calls it: each
callable is wrapped in a C function pointer (:mod:`ctypes`, ``double f(double t, double
omega, double P_man)``; ctypes takes the GIL for the call, so the kernels may run without
it), and :func:`call_input` calls that pointer from compiled code.  The march evaluates
the callable where it would look a table up: the throttle and the load at each
correction's node state, the spark at each event's (realization b) or node's (a, MVEM, the
quasi-steady charge) state, one value a call (the numpy sweeps call it on a whole sweep's
nodes at once).

An exception inside a callable cannot cross the compiled frames: the wrapper keeps the
first one, answers the kernel with the last good value (never NaN: the kernels index
tables by the spark), and raises the run's flag ``addresses[3]``, which the march reads
after each evaluation and answers with status 4; :meth:`InputCalls.raise_pending` then
raises the kept exception with a note naming the input and the time.  A callable that
returns NaN or an infinity is such an error too (ValueError), and so is a throttle angle
outside the engine's throttle range (``throttle_range``: the throttle area of eq. 3.21b is
defined there; the numpy sweeps' :func:`fpem.engine.air.airpath.throttle_area` raises on
such an angle, and the run's front door samples a callable at 1001 times only, so a
shorter excursion reaches the march) or a spark advance outside the closed part of the
cycle (``spark_range``; the numpy path's :class:`fpem.engine.commands.spark.SparkSchedule`
checks the same).

Measured on this host: 0.3 us a call of a plain lambda, 3 us of a scalar ``np.interp``.
"""

from __future__ import annotations

import ctypes

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["call_input", "InputCalls", "NONE"]

#: The C type of a wrapped input: ``double f(double t, double omega, double P_man)``.
_CALL = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_double)

#: ``addresses`` of a run without callables.
NONE = np.zeros(4, np.int64)


@intrinsic
def call_input(typingctx, address, t, omega, p_man):
    """The wrapped input at ``address`` (an :class:`InputCalls` pointer) called with
    ``(t, omega, P_man)``, in compiled code."""
    sig = types.float64(types.int64, types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        dbl = ir.DoubleType()
        fn = builder.inttoptr(args[0], ir.FunctionType(dbl, [dbl, dbl, dbl]).as_pointer())
        return builder.call(fn, args[1:])
    return sig, codegen


class InputCalls:
    """The C function pointers of a run's callable inputs.

    ``addresses`` (int64, 4): the throttle's, the load's and the spark's pointers (0: that
    input is not a callable) and the error flag (1 once a callable failed).  The object
    keeps the wrappers alive: hold it for as long as a kernel may call them.
    """

    def __init__(self, throttle=None, load=None, spark=None, throttle_range=None,
                 spark_range=None):
        """``throttle_range``: ``(lowest, highest, text)``, the throttle angles the callable
        may return, deg, and the range's words for the message (None: any finite angle);
        ``spark_range`` the same of the spark advance (:func:`fpem.engine.params.
        spark_range`: the closed part of the cycle)."""
        self.addresses = np.zeros(4, np.int64)
        self.error: BaseException | None = None
        self._wrappers = []
        anything = (-np.inf, np.inf, "")
        for i, (name, fn, arity, bounds) in enumerate((
                ("throttle", throttle, 1, throttle_range or anything),
                ("load_torque", load, 2, anything),
                ("spark_advance_deg", spark, 3, spark_range or anything))):
            if fn is not None:
                wrapper = _CALL(self._wrap(name, fn, arity, bounds))
                self._wrappers.append(wrapper)
                self.addresses[i] = ctypes.cast(wrapper, ctypes.c_void_p).value

    def _wrap(self, name, fn, arity, bounds):
        """The wrapper of ``fn``, which takes the first ``arity`` of ``(t, omega, P_man)``
        (written out per arity: the wrapper's own cost is part of every call) and must
        return a finite value within ``bounds = (lowest, highest, their words)``."""
        last = [0.0]
        call = fn if arity == 3 else (lambda t, w, p: fn(t, w)) if arity == 2 else \
            (lambda t, w, p: fn(t))
        lo, hi, words = bounds

        def wrapper(t, omega, p_man):
            if self.error is None:
                try:
                    value = float(call(t, omega, p_man))
                except BaseException as exc:  # kept, raised after the kernel returns
                    exc.add_note(f"(raised by the {name} callable at "
                                 f"{_state_text(arity, t, omega, p_man)}, called from the "
                                 f"step march)")
                    self._fail(exc)
                else:
                    finite = value - value == 0.0
                    if finite and lo <= value <= hi:   # (a throttle: within its range)
                        last[0] = value
                    elif finite:
                        self._fail(ValueError(f"{name}: {value:g} deg at "
                                              f"{_state_text(arity, t, omega, p_man)} lies "
                                              f"outside {words} (the callable's value, "
                                              f"called from the step march)"))
                    else:
                        self._fail(ValueError(f"{name}: the callable returned {value} at "
                                              + _state_text(arity, t, omega, p_man)))
            return last[0]
        return wrapper

    def _fail(self, exc):
        self.error = exc
        self.addresses[3] = 1

    def raise_pending(self):
        """Raise the exception a callable raised during the last kernel call, if any."""
        if self.error is not None:
            exc, self.error = self.error, None
            self.addresses[3] = 0
            raise exc


def _state_text(arity, t, omega, p_man) -> str:
    parts = [f"t = {t:.6g} s", f"omega = {omega:.6g} rad/s", f"P_man = {p_man:.6g} Pa"]
    return ", ".join(parts[:arity])
