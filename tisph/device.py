"""Taichi code in modules that import without Taichi.

Scene validation reads the effects' parameter declarations and evaluates motion laws on
the host, and `tisph schema` / `tisph check` should not start Taichi. Modules holding
such classes use the proxy `ti` below (Taichi is imported on first attribute access),
`from __future__ import annotations` (so that `ti.template()` annotations stay strings
until compiled) and mark their Taichi functions with `@func`; `compile(cls)` turns the
marked functions into `ti.func`s and the class into a `ti.data_oriented` one when a
Simulation first builds it.
"""

from __future__ import annotations

import importlib
import math
import sys


def _host_static(x, *xs):
    return (x, *xs) if xs else x


# What host code (motion laws evaluated during scene validation) calls before Taichi is
# imported, with Taichi's Python-scope meaning: scene checks do not start Taichi (~1-2 s).
_HOST = {"static": _host_static, "sin": math.sin, "cos": math.cos}


class _LazyTaichi:
    """Stands for the `taichi` module; imports it on first use (but `static`, `sin` and
    `cos` on the host before that: kernels are compiled after Taichi is imported, and get
    Taichi's own)."""

    def __getattr__(self, name):
        if name in _HOST and "taichi" not in sys.modules:
            return _HOST[name]
        return getattr(importlib.import_module("taichi"), name)


ti = _LazyTaichi()


class _DeviceFunc:
    """A function to be compiled as `ti.func` (see `compile`). (Kernels stay in modules
    that import Taichi: `ti.kernel` recognises methods only inside a class body.)"""

    def __init__(self, fn):
        self.fn = fn
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__


def func(fn):
    """Mark `fn` (a method) as a Taichi function of its class."""
    return _DeviceFunc(fn)


def is_marked(v) -> bool:
    return isinstance(v, _DeviceFunc)


def compile(cls):
    """Make the marked methods of `cls` and its bases Taichi functions (once); return the
    class, data-oriented."""
    import taichi

    for klass in reversed(cls.__mro__[:-1]):  # not `object`
        if klass.__dict__.get("_device_compiled"):
            continue
        for name, v in list(vars(klass).items()):
            if isinstance(v, _DeviceFunc):
                fn = v.fn
                fn.__annotations__ = {k: eval(a, fn.__globals__) if isinstance(a, str) else a
                                      for k, a in fn.__annotations__.items()}
                setattr(klass, name, taichi.func(fn))
        klass._device_compiled = True
    return taichi.data_oriented(cls)


_functions: dict = {}


def function(fn):
    """The Taichi function of a module-level function `fn` written for both host and
    device (its `ti.template()` annotations as strings), made once."""
    if fn not in _functions:
        import taichi

        fn.__annotations__ = {k: eval(a, fn.__globals__) if isinstance(a, str) else a
                              for k, a in fn.__annotations__.items()}
        _functions[fn] = taichi.func(fn)
    return _functions[fn]


class ScalarBlock:
    """Read and write the float32 members of 0-d Taichi struct fields (the device clock, a
    body's work, the diagnostics' totals) with one kernel launch each way. Taichi's own
    `to_numpy`/`from_numpy`/`fill` on a struct compile and launch one kernel per member: for
    the gate scene 33 small kernels, 3.6 s of its 21 s compile (measured, cold cache)."""

    def __init__(self, struct_field):
        import numpy as np
        import taichi

        self.keys = tuple(struct_field.keys)
        members = tuple(struct_field.get_member_field(k) for k in self.keys)
        n = len(members)
        arr = taichi.types.ndarray(dtype=taichi.f32, ndim=1)

        def _get(out):
            for _ in range(1):
                for k in taichi.static(range(n)):
                    out[k] = members[k][None]

        def _set(values):
            for _ in range(1):
                for k in taichi.static(range(n)):
                    members[k][None] = values[k]

        # (annotations set here: this module's are strings, `from __future__ import annotations`)
        _get.__annotations__, _set.__annotations__ = {"out": arr}, {"values": arr}
        self._get, self._set, self._np = taichi.kernel(_get), taichi.kernel(_set), np

    def read(self) -> dict:
        """{member: numpy float32 scalar}."""
        out = self._np.zeros(len(self.keys), self._np.float32)
        self._get(out)
        return dict(zip(self.keys, out))

    def write(self, values: dict) -> None:
        """Set every member from `values` ({member: number})."""
        self._set(self._np.array([values[k] for k in self.keys], self._np.float32))
