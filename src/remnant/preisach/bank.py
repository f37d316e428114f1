"""Many independent Preisach actuators stepped together: the public engine API."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from .._jit import set_threads
from ..declare import array_field, pack_type
from ..errors import InputError, InputTypeError
from . import kernels as K
from .material import Material

DEFAULT_CAPACITY = 32


@dataclass(frozen=True)
class Interface:
    """A Preisach interface given by the input history that makes it.

    Parameters
    ----------
    extrema : sequence of float
        The alternating turning points of the input, applied in order from
        ``start`` saturation; the last entry is the current input. The paper's
        ``I0`` (alpha = 1400 for beta <= -800, beta = -800 for 0 <= alpha <=
        1400) is ``Interface([1400, -800, 0])`` on ``[-1400, 1400]``.
    start : {"negative", "positive"}
        The saturation the history starts from.

    A valid staircase alternates strictly in direction (the first move leaves
    the starting saturation) and its ranges shrink: every maximum is at most
    the previous maximum and every minimum at least the previous minimum.
    """

    extrema: tuple
    start: str = "negative"

    def __init__(self, extrema, start: str = "negative"):
        try:
            x = np.atleast_1d(np.asarray(extrema, dtype=np.float64))
        except (TypeError, ValueError):
            raise InputError(f"Interface extrema must be real numbers, got {extrema!r}") from None
        if x.ndim != 1:
            raise InputError(f"Interface extrema must be a 1-D sequence, got shape {x.shape}")
        if start not in ("negative", "positive"):
            raise InputError(f"Interface start must be 'negative' or 'positive', got {start!r}")
        object.__setattr__(self, "extrema", tuple(float(v) for v in x))
        object.__setattr__(self, "start", start)

    def validate(self, u_min: float, u_max: float) -> None:
        """Raise ``ValueError`` naming the first entry that breaks the staircase rules."""
        x = self.extrema
        for k, v in enumerate(x):
            if not np.isfinite(v):
                raise InputError(f"Interface extrema[{k}] is {v}: turning points must be finite")
            if not u_min <= v <= u_max:
                raise InputError(f"Interface extrema[{k}] = {v:g} is outside the input range "
                                 f"[{u_min:g}, {u_max:g}]")
        prev = u_min if self.start == "negative" else u_max
        lo, hi = u_min, u_max  # the previous minimum and maximum
        rising = self.start == "negative"
        for k, v in enumerate(x):
            if rising:
                if not v > prev:
                    raise InputError(f"Interface extrema[{k}] = {v:g} must rise above the previous "
                                     f"turning point {prev:g} (turning points alternate)")
                if v > hi:
                    raise InputError(f"Interface extrema[{k}] = {v:g} exceeds the earlier maximum {hi:g}: "
                                     "maxima of a staircase must not increase")
                hi = v
            else:
                if not v < prev:
                    raise InputError(f"Interface extrema[{k}] = {v:g} must fall below the previous "
                                     f"turning point {prev:g} (turning points alternate)")
                if v < lo:
                    raise InputError(f"Interface extrema[{k}] = {v:g} is below the earlier minimum {lo:g}: "
                                     "minima of a staircase must not decrease")
                lo = v
            prev = v
            rising = not rising


InitialState = str | Interface | Sequence[Interface]



def checked_interface(name: str, value, u_min: float, u_max: float) -> Interface:
    """``value`` if it is an :class:`Interface` valid on ``[u_min, u_max]``; a one-line input error otherwise."""
    if not isinstance(value, Interface):
        raise InputTypeError(f"{name} must be a remnant.Interface, got {type(value).__name__}")
    try:
        value.validate(u_min, u_max)
    except ValueError as exc:
        raise InputError(f"{name} is not a valid interface: {exc}") from None
    return value


@dataclass
class BankState:
    """Struct-of-arrays state of an :class:`ActuatorBank`; saving these restores it exactly.

    Attributes
    ----------
    stack : ndarray, float64, shape (count, capacity)
        Alternating dominant extrema; ``stack[i, 0] = u_max``, even slots are
        maxima, odd slots minima; entries above ``depth[i]`` are unused.
    psum : ndarray, float64, shape (count, capacity)
        Cached partial sums: ``psum[i, k] = E_tot + 2 sum_{j<=k} E(stack[i, j], stack[i, j-1])``.
    depth : ndarray, int64, shape (count,)
        Index ``K`` of the top of each stack (the start of the current segment).
    last : ndarray, float64, shape (count,)
        The current (last applied, clipped) input of each actuator.
    drops : ndarray, int64, shape (count,)
        How many inner loops were dropped because the stack was full.

    Each field declares its dtype, dims and units (:func:`remnant.declare.array_field`); store
    layouts, checkpoints and kernel argument packs derive from them.
    """

    stack: np.ndarray = array_field("float64", ("channel", "stack_slot"), "V", "alternating dominant extrema")
    psum: np.ndarray = array_field("float64", ("channel", "stack_slot"), "nm", "cached partial sums of the output")
    depth: np.ndarray = array_field("int64", ("channel",), "1", "top of each stack")
    last: np.ndarray = array_field("float64", ("channel",), "V", "last applied (clipped) input")
    drops: np.ndarray = array_field("int64", ("channel",), "1", "inner loops dropped on a full stack")

    def copy(self) -> BankState:
        return BankState(*(getattr(self, f.name).copy() for f in fields(self)))

    @property
    def nbytes_per_actuator(self) -> float:
        """Bytes of state per actuator."""
        count = self.depth.shape[0]
        return sum(getattr(self, f.name).nbytes for f in fields(self)) / max(count, 1)


#: the kernels' argument pack of a BankState, derived from its declaration
BankPack = pack_type(BankState, "BankPack", module=__name__)


def _real_array(name: str, value, shape: tuple) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype != np.float64:  # the common case skips the dtype tests
        if arr.dtype == object or arr.dtype == np.bool_ or not (
                np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise InputError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    if arr.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.float64)


# Calls with less work than this (in sample-equivalents: a pulse counts 4) run on the calling
# thread alone: waking the other threads costs tens of microseconds on a quiet host, and on a
# busy one the call waits for a descheduled worker at the closing barrier (measured here, load
# 8 on 2 cores: a 1024-actuator pulse took 21 us on 1 thread and a median 9 ms on 2).
_SERIAL_WORK = 1 << 15
_PULSE_WORK = 4  # sample-equivalents of one pulse (or one output)


def _threaded(work: int) -> bool:
    """Whether an engine call of ``work`` sample-equivalents runs on threads (:func:`_launch`)."""
    return work >= _SERIAL_WORK


def _launch(kernel, work: int, *args, body=None, rows: int = 0) -> None:
    """Call the parallel ``kernel(*args)``, on one thread when ``work`` is below ``_SERIAL_WORK``.

    With ``body`` (the serial compilation of the same source over rows ``r0 <= r < r1``, e.g.
    :func:`~remnant.preisach.kernels._pulse_rows`), the kernel is called as ``kernel(0, rows,
    *args)`` and a small call runs ``body(0, rows, *args)`` instead: the same code and the same
    bits, and a run whose engine calls are all small never compiles the parallel kernel (a cold
    first run saves its compile time).
    """
    if body is not None:
        (kernel if _threaded(work) else body)(0, rows, *args)
        return
    if _threaded(work):
        kernel(*args)
        return
    threads = set_threads(None)
    if threads == 1:
        kernel(*args)
        return
    set_threads(1)
    try:
        kernel(*args)
    finally:
        set_threads(threads)


# Below this many entries a NumPy reduction beats launching the parallel
# ``_first_nonfinite`` kernel (a launch costs tens of microseconds).
_SMALL_CHECK = 1 << 16


def _check_finite(name: str, arr: np.ndarray) -> None:
    """Raise ``ValueError`` naming the first non-finite entry of a 1-D or 2-D array."""
    a2 = arr.reshape(arr.shape[0], -1) if arr.ndim != 2 else arr
    if a2.size == 0:
        return
    if a2.size <= _SMALL_CHECK and np.isfinite(np.add.reduce(a2, axis=None)):
        return  # a NaN or inf anywhere makes the sum non-finite; overflow only falls through
    first = np.empty(a2.shape[0], dtype=np.int64)
    K._first_nonfinite(a2, first)
    rows = np.flatnonzero(first >= 0)
    if rows.size:
        i = int(rows[0])
        t = int(first[i])
        where = f"actuator {i}, sample {t}" if arr.ndim == 2 else f"actuator {i}"
        raise InputError(f"{name} holds {a2[i, t]} at {where}: inputs must be finite")


class ActuatorBank:
    """``count`` independent Preisach actuators of one material.

    Parameters
    ----------
    material : Material
        The Preisach weights ``mu`` shared by all actuators.
    count : int
        Number of actuators.
    initial : {"negative", "positive"} or Interface or sequence of Interface
        Starting state: a saturation, one :class:`Interface` for every
        actuator, or one Interface per actuator.
    gain, offset : array_like, shape (count,), optional
        Per-actuator output ``y_i = gain_i * P_i(u) + offset_i``, to model
        actuator-to-actuator spread (default 1 and 0).
    capacity : int
        Slots in each memory stack (>= 4). When a turning point would
        overflow it, the innermost closed loop is dropped (a small error,
        counted in :attr:`stats`). Inputs on the ``n + 1`` grid nodes never
        need more than ``n + 2`` slots.

    Notes
    -----
    Inputs beyond ``[u_min, u_max]`` saturate: they act as the nearest bound.
    """

    #: The module of kernels that steps the state (a frozen older engine in ``remnant bench engine``).
    _kernels = K

    def __init__(self, material: Material, count: int, initial: InitialState = "negative",
                 gain=None, offset=None, capacity: int = DEFAULT_CAPACITY):
        if not isinstance(material, Material):
            raise InputTypeError(f"material must be a remnant.Material, got {type(material).__name__}")
        if isinstance(count, bool) or int(count) != count or count < 1:
            raise InputError(f"count must be a positive integer, got {count!r}")
        if isinstance(capacity, bool) or int(capacity) != capacity or capacity < 4:
            raise InputError(f"capacity must be an integer >= 4, got {capacity!r}")
        self.material = material
        self.count = int(count)
        self.capacity = int(capacity)
        self.gain = self._spread("gain", gain, 1.0)
        self.offset = self._spread("offset", offset, 0.0)
        self.state = self._initial_state(initial)

    # -- construction -------------------------------------------------------
    def _spread(self, name, value, default):
        if value is None:
            return np.full(self.count, default)
        arr = _real_array(name, np.broadcast_to(value, (self.count,)) if np.ndim(value) == 0 else value,
                          (self.count,))
        _check_finite(name, arr)
        return arr.copy()

    def _saturated(self, positive: np.ndarray) -> BankState:
        m = self.material
        stack = np.zeros((self.count, self.capacity))
        psum = np.zeros((self.count, self.capacity))
        etot = m.total_weight
        stack[:, 0], psum[:, 0] = m.u_max, etot
        stack[:, 1], psum[:, 1] = m.u_min, -etot
        stack[:, 2], psum[:, 2] = m.u_max, etot
        depth = np.where(positive, 2, 1).astype(np.int64)
        last = np.where(positive, m.u_max, m.u_min)
        return BankState(stack, psum, depth, last, np.zeros(self.count, dtype=np.int64))

    def _initial_state(self, initial) -> BankState:
        m = self.material
        if isinstance(initial, str):
            if initial not in ("negative", "positive"):
                raise InputError(f"initial must be 'negative', 'positive' or an Interface, got {initial!r}")
            return self._saturated(np.full(self.count, initial == "positive"))
        if isinstance(initial, Interface):
            interfaces = [initial]
        else:
            interfaces = list(initial)
            if len(interfaces) != self.count:
                raise InputError(f"initial holds {len(interfaces)} interfaces for {self.count} actuators")
        for k, itf in enumerate(interfaces):
            checked_interface(f"initial[{k}]", itf, m.u_min, m.u_max)
        width = max(len(itf.extrema) for itf in interfaces)
        rows = np.empty((len(interfaces), max(width, 1)))
        for k, itf in enumerate(interfaces):
            x = itf.extrema or ((m.u_min,) if itf.start == "negative" else (m.u_max,))
            rows[k, :len(x)] = x
            rows[k, len(x):] = x[-1]  # repeating the current input changes nothing
        positive = np.array([itf.start == "positive" for itf in interfaces])
        if len(interfaces) == 1:
            rows = np.repeat(rows, self.count, axis=0)
            positive = np.repeat(positive, self.count)
        self.state = self._saturated(positive)
        self._run_apply(np.ascontiguousarray(rows), np.empty_like(rows))
        return self.state

    @classmethod
    def from_state(cls, material: Material, state: BankState, gain=None, offset=None) -> ActuatorBank:
        """Rebuild a bank from a saved :class:`BankState` (validated, then copied)."""
        count, capacity = np.shape(state.stack)
        bank = cls(material, count, gain=gain, offset=offset, capacity=capacity)
        st = BankState(
            stack=_real_array("state.stack", state.stack, (count, capacity)).copy(),
            psum=_real_array("state.psum", state.psum, (count, capacity)).copy(),
            depth=np.array(state.depth, dtype=np.int64).reshape(count),
            last=_real_array("state.last", state.last, (count,)).copy(),
            drops=np.array(state.drops, dtype=np.int64).reshape(count),
        )
        if st.depth.min() < 0 or st.depth.max() >= capacity:
            raise InputError(f"state.depth must lie in [0, {capacity - 1}]")
        bank.state = st
        return bank

    # -- stepping -----------------------------------------------------------
    def kernel_grid(self) -> tuple:
        """``(T, u_min, u_max, inv_du, n)``: the material's Everett table and grid as the kernels take them."""
        m = self.material
        return m.everett, m.u_min, m.u_max, m.n / (m.u_max - m.u_min), m.n

    def _run_apply(self, U, out, serial: bool = False):
        """:meth:`apply` without checks; ``serial`` runs the serial flavour on the calling thread whatever the size
        (for a small probe: a run then never compiles the parallel kernel for it)."""
        T, lo, hi, inv, n = self.kernel_grid()
        s = self.state
        _launch(self._kernels._apply, 0 if serial else U.size, U, T, lo, hi, inv, n, s.stack, s.psum, s.depth, s.last,
                self.gain, self.offset, s.drops, out, body=getattr(self._kernels, "_apply_rows", None), rows=U.shape[0])

    def apply(self, U, out=None) -> np.ndarray:
        """Apply input samples and advance the state.

        Parameters
        ----------
        U : array_like, shape (count, T)
            Row ``i`` holds the input samples of actuator ``i``, in order.
            Values beyond ``[u_min, u_max]`` saturate.
        out : ndarray, float64, C-contiguous, shape (count, T), optional
            Where to write the outputs; reusing one avoids allocating per call.

        Returns
        -------
        Y : ndarray, shape (count, T)
            ``Y[i, t]`` is the output of actuator ``i`` after sample ``t``.

        Raises
        ------
        ValueError
            On a wrong shape or dtype, or a NaN/inf sample (naming the
            actuator and sample); the state is then left unchanged.
        """
        arr = np.asarray(U)
        if arr.ndim != 2 or arr.shape[0] != self.count:
            raise InputError(f"U must have shape (count={self.count}, T), got {arr.shape}")
        arr = _real_array("U", arr, arr.shape)
        _check_finite("U", arr)
        if out is None:
            out = np.empty(arr.shape)
        elif not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.shape == arr.shape
                  and out.flags.c_contiguous and out.flags.writeable):
            raise InputError(f"out must be a writeable C-contiguous float64 array of shape {arr.shape}")
        if arr.shape[1]:
            self._run_apply(arr, out)
        return out

    def pulse(self, w, channels=None, out=None) -> np.ndarray:
        """Apply one triangular pulse ``0 -> w_i -> 0`` and return the remnants after it.

        Exact and event-level: only the turning points are processed. If an
        actuator's input is not at zero, it first moves to zero.

        Parameters
        ----------
        w : array_like, shape (count,) or (len(channels),)
            Pulse amplitudes ``w_k`` (saturating beyond the input range).
        channels : array_like of int, optional
            Distinct actuator indices to pulse; the others are left alone.
        out : ndarray, float64, C-contiguous, shape (len(w),), optional
            Where to write the remnants (as for :meth:`pulse_train`). In a loop
            of many calls, reusing one saves a fresh allocation per call, and
            the page faults of writing it when the allocator has returned that
            memory to the system (measured once: 60-70 of 320 us per call over
            16384 actuators; inside ``remnant bench engine`` no difference).

        Returns
        -------
        ndarray, shape (len(w),)
            The remnant ``gamma(w_k, I_k)``: the output back at zero input
            (``out`` when given).
        """
        w = np.asarray(w)
        if out is None:
            return self.pulse_train(w.reshape(-1, 1) if w.ndim == 1 else w, channels)[:, 0]
        if w.ndim != 1:
            raise InputError(f"pulse amplitudes must be one per actuator (1-D) with out=, got shape {w.shape}")
        if not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.shape == w.shape
                and out.flags.c_contiguous and out.flags.writeable):
            raise InputError(f"out must be a writeable C-contiguous float64 array of shape {w.shape}, like w")
        self.pulse_train(w.reshape(-1, 1), channels, out=out.reshape(-1, 1))
        return out

    def pulse_train(self, W, channels=None, out=None) -> np.ndarray:
        """Apply ``W.shape[1]`` pulses per actuator in order; return every remnant.

        Parameters
        ----------
        W : array_like, shape (rows, P)
            ``W[r, k]`` is the amplitude of pulse ``k`` on actuator
            ``channels[r]`` (or ``r`` when ``channels`` is None, then
            ``rows == count``).
        channels : array_like of int, optional
            Distinct actuator indices.
        out : ndarray, float64, C-contiguous, shape (rows, P), optional
            Where to write the remnants; reusing one avoids allocating per call.

        Returns
        -------
        ndarray, shape (rows, P)
            The remnant after each pulse.
        """
        idx = self._channels(channels)
        arr = np.asarray(W)
        if arr.ndim != 2 or arr.shape[0] != idx.shape[0]:
            raise InputError(f"pulse amplitudes must have shape ({idx.shape[0]}, P), got {arr.shape}")
        arr = _real_array("pulse amplitudes", arr, arr.shape)
        _check_finite("pulse amplitudes", arr)
        if out is None:
            out = np.empty(arr.shape)
        elif not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.shape == arr.shape
                  and out.flags.c_contiguous and out.flags.writeable):
            raise InputError(f"out must be a writeable C-contiguous float64 array of shape {arr.shape}")
        self._pulse_into(idx, arr, out)
        return out

    def _pulse_into(self, idx, W, out) -> None:
        """:meth:`pulse_train` without checks: ``idx`` distinct int64, ``W`` and ``out`` C-contiguous float64."""
        T, lo, hi, inv, n = self.kernel_grid()
        s = self.state
        _launch(self._kernels._pulse, _PULSE_WORK * W.size, idx, W, T, lo, hi, inv, n, s.stack, s.psum, s.depth, s.last,
                self.gain, self.offset, s.drops, out, body=getattr(self._kernels, "_pulse_rows", None),
                rows=W.shape[0])

    def _channels(self, channels) -> np.ndarray:
        if channels is None:
            every = getattr(self, "_every", None)
            if every is None or every.shape[0] != self.count:
                every = np.arange(self.count, dtype=np.int64)
                every.setflags(write=False)  # shared between calls
                self._every = every
            return every
        idx = np.asarray(channels)
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise InputError(f"channels must be a 1-D array of integers, got {idx.dtype} shape {idx.shape}")
        idx = idx.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= self.count):
            bad = idx[(idx < 0) | (idx >= self.count)][0]
            raise InputError(f"channel {bad} is out of range 0..{self.count - 1}")
        if np.unique(idx).size != idx.size:
            raise InputError("channels must be distinct (one pulse per actuator per call)")
        return np.ascontiguousarray(idx)

    # -- inspection ---------------------------------------------------------
    @property
    def output(self) -> np.ndarray:
        """Output of every actuator at its current input, shape (count,)."""
        out = np.empty(self.count)
        T, lo, hi, inv, n = self.kernel_grid()
        s = self.state
        _launch(K._output, _PULSE_WORK * self.count, T, lo, inv, n, s.stack, s.psum, s.depth, s.last, self.gain,
                self.offset, out, body=K._output_rows, rows=self.count)
        return out

    @property
    def stats(self) -> dict:
        """Counters: ``drops`` (inner loops dropped on full stacks), ``max_depth`` in use."""
        s = self.state
        return {"drops": int(s.drops.sum()), "max_depth": int(s.depth.max()), "capacity": self.capacity}

    def subset(self, channels) -> ActuatorBank:
        """An independent bank of some actuators (their state, gain and offset copied)."""
        idx = self._channels(channels)
        new = object.__new__(ActuatorBank)
        new.material, new.count, new.capacity = self.material, int(idx.size), self.capacity
        new.gain, new.offset = self.gain[idx].copy(), self.offset[idx].copy()
        s = self.state
        new.state = BankState(s.stack[idx].copy(), s.psum[idx].copy(), s.depth[idx].copy(), s.last[idx].copy(),
                              s.drops[idx].copy())
        return new

    def copy(self) -> ActuatorBank:
        """An independent copy (state, gain and offset are copied; the material is shared)."""
        new = object.__new__(ActuatorBank)
        new.material = self.material
        new.count = self.count
        new.capacity = self.capacity
        new.gain = self.gain.copy()
        new.offset = self.offset.copy()
        new.state = self.state.copy()
        return new

    def __repr__(self) -> str:
        return f"ActuatorBank(count={self.count}, material={self.material!r}, capacity={self.capacity})"
