"""MuJoCo's C API inside compiled kernels: ``mj_step`` and ``d->time``.

``mj_step`` is declared to numba as an ``@intrinsic`` that calls the C symbol of the
``libmujoco`` shipped in the mujoco wheel, loaded once into the process with
``llvmlite.binding.load_library_permanently``; unlike a ctypes function pointer, an
intrinsic lets the kernels that call it be cached (``cache=True``): the compiled code
refers to the symbol by name, resolved again in every process. Structs are passed as
their addresses (``MjModel._address``, ``MjData._address``).

``d->time`` has no array view in the Python bindings; :func:`time_offset` finds its byte
offset inside ``mjData`` once (by writing two distinct times through the bindings and
looking for them), and :func:`time_view` gives it as an array a kernel reads. :func:`f64_vector` and
:func:`f64_matrix` view a data's float64 buffers (``MjData.qpos.ctypes.data`` and the like)
inside a kernel, so one compiled call can step many ``MjData``.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import llvmlite.binding as llvm
import mujoco
import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from quadrig_mj import jit  # noqa: F401  (the cache directory and the compile notice)
from quadrig_mj.errors import QuadrigError
from quadrig_mj.resources import package_dir


def library_path() -> Path:
    """The MuJoCo shared library of the installed mujoco wheel."""
    pkg = package_dir("mujoco")
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco*.dll"):
        found = sorted(pkg.glob(pattern))
        if found:
            return found[0]
    raise QuadrigError(f"no MuJoCo shared library in {pkg} (libmujoco.so, .dylib or .dll)")


llvm.load_library_permanently(str(library_path()))


@intrinsic
def mj_step(typingctx, m_addr, d_addr):  # type: ignore[no-untyped-def]
    """``mj_step(m, d)`` on the structs at addresses ``m_addr``, ``d_addr`` (int64)."""
    sig = types.void(types.int64, types.int64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "mj_step")
        builder.call(fn, [builder.inttoptr(args[0], ptr), builder.inttoptr(args[1], ptr)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _f64_ptr(typingctx, addr):  # type: ignore[no-untyped-def]
    """The address ``addr`` (int64) as a pointer to float64."""
    sig = types.CPointer(types.float64)(types.int64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.inttoptr(args[0], ir.DoubleType().as_pointer())

    return sig, codegen


@intrinsic
def borrow(typingctx, arr):  # type: ignore[no-untyped-def]
    """A view of the array ``arr`` that holds no reference (its meminfo NULL): passing it
    on to other kernels costs no reference counting. numba increfs every array argument of
    a call it does not inline, and each incref and decref is an atomic instruction: the
    whole-run loop's ~80 array arguments per sample cost ~0.7 us of a ~5.5 us physics step
    (``perf``, issue 16). The caller must keep ``arr`` alive while the view is used and
    must not let the view escape: bind it only to a kernel's own array arguments, which
    the Python caller holds for the call."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        src = context.make_array(arr)(context, builder, value=args[0])
        out = context.make_array(arr)(context, builder)
        for name in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(out, name, getattr(src, name))
        out.meminfo = cgutils.get_null_value(out.meminfo.type)
        out.parent = cgutils.get_null_value(out.parent.type)
        return out._getvalue()

    return arr(arr), codegen


@numba.njit(cache=True)
def f64_vector(addr: int, n: int):  # type: ignore[no-untyped-def]
    """The ``n`` float64 values at address ``addr`` as an array (a view: the caller keeps
    the buffer alive)."""
    return numba.carray(_f64_ptr(addr), n)


@numba.njit(cache=True)
def f64_matrix(addr: int, rows: int, cols: int):  # type: ignore[no-untyped-def]
    """The ``rows`` x ``cols`` float64 values (C order) at address ``addr`` as an array
    (a view)."""
    return numba.carray(_f64_ptr(addr), (rows, cols))


def time_view(d: mujoco.MjData) -> np.ndarray:
    """``d->time`` [s] as a (1,) float64 array viewing the data (the caller keeps ``d``
    alive), for kernels that step the data and check its clock."""
    return np.ctypeslib.as_array((ctypes.c_double * 1).from_address(d._address + time_offset()))


@functools.cache
def time_offset() -> int:
    """Byte offset of ``time`` inside ``mjData`` (found once per process).

    Writes a marker time through the bindings and reads the struct forward from its start
    until the marker appears (so nothing past the field is read), then checks the offset
    with a second marker."""
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    d = mujoco.MjData(m)
    first, second = 1234.56789012345, -9876.54321098765
    d.time = first
    for off in range(0, 1 << 22, 8):
        if ctypes.c_double.from_address(d._address + off).value == first:
            d.time = second
            if ctypes.c_double.from_address(d._address + off).value == second:
                return off
            d.time = first
    raise QuadrigError("cannot locate mjData.time in this MuJoCo build")
