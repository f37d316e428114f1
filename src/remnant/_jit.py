"""The one place where numba's compilation flags are set.

Every kernel in the package is decorated with :func:`kernel` (serial),
:func:`inline_kernel` (a helper inlined into its callers),
:func:`noalloc_kernel` (serial, allocating nothing, no reference counting) or
:func:`parallel_kernel` (``prange`` over actuators). Nothing else calls
``numba.njit`` directly. :func:`prefetch` and :func:`prefetch2` are the one cache hint the kernels use.

Flags
-----
fastmath
    A set, not ``True``: ``nnan`` and ``ninf`` are left out, because the
    wrappers and some kernels test for non-finite values and LLVM would fold
    those tests away under ``nnan``. ``reassoc`` is left out too, so sums keep
    the order written in the kernel and results do not depend on the
    vectoriser's choices.
cache
    On by default (first-call compile of a parallel kernel costs about a
    second). Set ``REMNANT_NUMBA_CACHE=0`` to switch it off; CI instead points
    ``NUMBA_CACHE_DIR`` at a fresh folder, since numba's cache can miss an
    edit to a jitted callee in another module.

    numba's cache keys a compilation by the function's module, qualified name,
    first line, bytecode and argument types, but not by the flags: one source
    compiled twice (``_pulse`` parallel and ``_pulse_rows`` serial) would share
    one cache entry, and whichever was compiled first would be served to the
    other in every later process. So every flavour compiles a copy of the
    function whose qualified name carries the flavour (``_pulse_py.serial``,
    ``_pulse_py.parallel``), each with its own cache index; none reads an index
    written before flavours were named (such an index may hold the wrong one).
"""

from __future__ import annotations

import os
import types

import numba
from llvmlite import ir as llvm_ir
from numba.core import cgutils
from numba.extending import intrinsic

from .errors import InputError

FASTMATH = frozenset({"nsz", "arcp", "contract", "afn"})
CACHE = os.environ.get("REMNANT_NUMBA_CACHE", "1") not in ("0", "false", "no", "off")

prange = numba.prange


def _prefetch_codegen(context, builder, signature, args):
    aryty = signature.args[0]
    ary = context.make_array(aryty)(context, builder, args[0])
    index = [context.cast(builder, v, t, numba.types.intp) for v, t in zip(args[1:], signature.args[1:], strict=True)]
    index += [context.get_constant(numba.types.intp, 0)] * (aryty.ndim - len(index))
    ptr = cgutils.get_item_pointer(context, builder, aryty, ary, index, wraparound=False, boundscheck=False)
    i8p, i32 = llvm_ir.IntType(8).as_pointer(), llvm_ir.IntType(32)
    fn = cgutils.get_or_insert_function(builder.module, llvm_ir.FunctionType(llvm_ir.VoidType(), [i8p, i32, i32, i32]),
                                        "llvm.prefetch.p0")
    builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])  # read, locality 3, data cache
    return context.get_dummy_value()


def _prefetch_signature(arr, *idx):
    if not (isinstance(arr, numba.types.Array) and len(idx) <= arr.ndim <= 2
            and all(isinstance(i, numba.types.Integer) for i in idx)):
        return None
    return numba.types.void(arr, *idx)


@intrinsic
def prefetch(typingctx, arr, idx):
    """Hint that the cache line holding ``arr[idx]`` (``arr[idx, 0]`` for a 2-D array) is wanted soon.

    The package's one cache hint (with :func:`prefetch2`). A no-op for the results: LLVM's
    ``llvm.prefetch`` (read, keep in every cache level), which never faults, so an index one past the
    end is harmless. For kernels whose loop bodies gather many per-channel arrays at scattered
    channels: a long body with calls holds the next channel's loads back until it retires, so each
    one waits out a cache miss in turn; a short pass of prefetches first lets them overlap. Only
    integer indices are accepted.
    """
    sig = _prefetch_signature(arr, idx)
    return None if sig is None else (sig, _prefetch_codegen)


@intrinsic
def prefetch2(typingctx, arr, i, j):
    """:func:`prefetch` of the cache line holding ``arr[i, j]`` of a 2-D array."""
    sig = _prefetch_signature(arr, i, j)
    return None if sig is None else (sig, _prefetch_codegen)


def _flavoured(fn, flavour: str):
    """A copy of ``fn`` whose qualified name ends in ``.flavour``.

    The copy shares the code, globals, defaults and closure, so it compiles to the same machine code
    as ``fn`` under the same flags; only numba's cache files are named apart. ``_remnant_name`` keeps
    the source's own name for :func:`uncached`.
    """
    out = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    out.__qualname__ = f"{fn.__qualname__}.{flavour}"
    out.__doc__, out.__module__, out.__kwdefaults__ = fn.__doc__, fn.__module__, fn.__kwdefaults__
    out._remnant_name = fn.__qualname__
    return out


def kernel(fn):
    """Compile ``fn`` as a serial, no-Python kernel with the package's flags."""
    return numba.njit(cache=CACHE, fastmath=set(FASTMATH), error_model="numpy")(_flavoured(fn, "serial"))


def inline_kernel(fn):
    """Compile ``fn`` as a small serial helper that numba inlines into its callers (``inline="always"``).

    Numba inlines at the level of its own IR: every call site re-types and
    re-optimises a copy, so a large helper called from many kernels costs
    compile time at each of them; compiled once with :func:`kernel` and
    called, they cost a call instead. Measured on a cold default ``remnant
    run``: 54 CPU s with the engine's ``_move`` inlined everywhere, 30 s with
    it called, but then giant-1024's shaping loop took 1.27x the CPU time.
    """
    return numba.njit(cache=CACHE, fastmath=set(FASTMATH), error_model="numpy", inline="always")(
        _flavoured(fn, "inline"))


def noalloc_kernel(fn):
    """Compile ``fn`` as a serial kernel that allocates nothing, without numba's reference counting.

    For a large body called from a thin parallel shell (the scheduler's per-segment slot loop) and
    for the helpers it calls: with numba's reference counts of their array arguments, giant-1024's
    slot loop took 2.9 CPU s instead of 2.4 with the body so compiled, and 2.18 instead of 1.98 s
    with its law and sensor helpers so compiled too (1 thread, measured 2026-12-18). An allocation
    inside such a kernel fails to compile.
    """
    return numba.njit(cache=CACHE, fastmath=set(FASTMATH), error_model="numpy", _nrt=False)(_flavoured(fn, "noalloc"))


def parallel_kernel(fn):
    """Compile ``fn`` as a parallel kernel (its ``prange`` loops run on threads)."""
    return numba.njit(cache=CACHE, fastmath=set(FASTMATH), error_model="numpy", parallel=True)(
        _flavoured(fn, "parallel"))


def uncached(*dispatchers) -> list[str]:
    """Names of the kernels among ``dispatchers`` that numba's on-disk cache cannot serve yet.

    A kernel counts as cached when its index file exists and matches its
    source file (numba drops an index whose source stamp changed), so a fresh
    ``NUMBA_CACHE_DIR``, a new install or an edited kernel module all count
    as cold. With caching switched off nothing is reported.
    """
    cold = []
    for d in dispatchers:
        index = getattr(getattr(d, "_cache", None), "_cache_file", None)
        if index is None:  # caching off (numba's NullCache)
            continue
        try:
            warm = bool(index._load_index())
        except Exception:  # an unreadable index: numba will recompile
            warm = False
        if not warm:
            cold.append(getattr(d.py_func, "_remnant_name", d.py_func.__qualname__))
    return cold


def set_threads(n: int | None) -> int:
    """Set numba's thread count for the calling thread and return the count in force.

    ``None`` leaves it unchanged. Raises ``ValueError`` when ``n`` is outside
    ``1..numba.config.NUMBA_NUM_THREADS``.
    """
    if n is not None:
        top = numba.config.NUMBA_NUM_THREADS
        if not 1 <= int(n) <= top:
            raise InputError(f"threads must be between 1 and {top} (NUMBA_NUM_THREADS), got {n}")
        numba.set_num_threads(int(n))
    return numba.get_num_threads()
