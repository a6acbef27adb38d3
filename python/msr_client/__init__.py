"""msr-client for Python: the controller's side of the msr-hil contract.

A thin ctypes layer over the msr-client C library (client/include/msr_client.h): the
window pick, the held reads, the stop rules, the stamps and the FINAL stop are the
library's, the same code our Rust controller runs. A controller started by
``msr-hil run --controller "python3 my_controller.py"`` finds its run in the
environment::

    import msr_client as msr

    with msr.Client(law="my-law") as c:
        c.wait_for_plant()
        while True:
            c.wait_period()
            r = c.read()
            if r >= msr.MSR_END:
                break
            if r == msr.MSR_FRESH:
                q, xm = c.decode()
                tau = ...
            c.send(tau)
        c.stop(r)

Errors raise :class:`MsrError` with the library's message; NumPy is optional (the
registers come as NumPy arrays when it is installed, as tuples otherwise).
"""

import ctypes
import os

from ._types import *  # noqa: F401,F403 (the header's constants and structs)
from ._types import (
    MSR_CONTRACT_VERSION,
    MSR_END,
    MSR_MODE_REALTIME,
    MSR_OK,
    MSR_OPEN_NO_SIGNALS,
    MsrControllerTelemetry,
    MsrCounts,
    MsrOpenOptions,
    MsrSensorFrame,
    MsrTick,
)

try:
    import numpy as _np
except ImportError:  # NumPy is optional
    _np = None

__all__ = ["Client", "MsrError", "library", "backward_difference", "counts_to_angle",
           "lvdt_to_position", "unwrap_near", "MsrControllerTelemetry", "MsrSensorFrame"]


class MsrError(RuntimeError):
    """A library call failed: ``code`` is its MSR_ERR_* code, the text its message."""

    def __init__(self, code, message):
        super().__init__(message)
        self.code = code


def _load():
    path = os.environ.get("MSR_CLIENT_LIB") or os.path.join(
        os.path.dirname(os.path.abspath(__file__)), "libmsr_client.so")
    lib = ctypes.CDLL(path)
    P = ctypes.POINTER
    c = ctypes
    sig = {
        "msr_last_error": ([], c.c_char_p),
        "msr_contract_version": ([], c.c_uint32),
        "msr_open": ([P(MsrOpenOptions), P(c.c_void_p)], c.c_int32),
        "msr_apply_rt": ([c.c_void_p], c.c_int32),
        "msr_wait_for_plant": ([c.c_void_p, c.c_double], c.c_int32),
        "msr_wait_period": ([c.c_void_p, P(MsrTick)], c.c_int32),
        "msr_read": ([c.c_void_p, P(MsrSensorFrame)], c.c_int32),
        "msr_send": ([c.c_void_p, P(c.c_double), c.c_uint32, P(MsrControllerTelemetry)],
                     c.c_int32),
        "msr_clear_faults": ([c.c_void_p, c.c_double], c.c_int32),
        "msr_stop": ([c.c_void_p, c.c_int32], c.c_int32),
        "msr_close": ([c.c_void_p], None),
        "msr_mode": ([c.c_void_p], c.c_int32),
        "msr_period_s": ([c.c_void_p], c.c_double),
        "msr_torque_limit": ([c.c_void_p, P(c.c_double)], c.c_int32),
        "msr_config_f64": ([c.c_void_p, c.c_char_p, P(c.c_double)], c.c_int32),
        "msr_scenario_path": ([c.c_void_p], c.c_char_p),
        "msr_counts": ([c.c_void_p, P(MsrCounts)], c.c_int32),
        "msr_now_ns": ([], c.c_uint64),
        "msr_counts_to_angle": ([c.c_uint32], c.c_double),
        "msr_lvdt_to_position": ([c.c_int16], c.c_double),
        "msr_unwrap_near": ([c.c_double, c.c_double], c.c_double),
        "msr_backward_difference": ([c.c_double, c.c_double, c.c_uint64, c.c_double],
                                    c.c_double),
    }
    for name, (args, res) in sig.items():
        f = getattr(lib, name)
        f.argtypes = args
        f.restype = res
    if lib.msr_contract_version() != MSR_CONTRACT_VERSION:
        raise MsrError(-6, f"{path} speaks contract version {lib.msr_contract_version()}, "
                           f"this package version {MSR_CONTRACT_VERSION}: reinstall it")
    return lib


library = _load()
"""The C library (ctypes)."""


def _check(code, what):
    if code < 0:
        raise MsrError(code, library.msr_last_error().decode() or what)
    return code


def counts_to_angle(counts):
    """A resolver count to its angle, rad, in (-pi, pi]."""
    return library.msr_counts_to_angle(counts)


def lvdt_to_position(code):
    """An LVDT code to the mass position, m."""
    return library.msr_lvdt_to_position(code)


def unwrap_near(angle, reference):
    """``angle`` unwrapped to within +-pi of ``reference``."""
    return library.msr_unwrap_near(angle, reference)


def backward_difference(x, prev, ticks, period_s):
    """``(x - prev) * (1 / (ticks * T))``, the library's (and our controller's) arithmetic."""
    return library.msr_backward_difference(x, prev, ticks, period_s)


class Client:
    """One controller's connection to its bench instance (from the environment the bench
    sets: MSR_HIL_INSTANCE, MSR_HIL_MODE, MSR_HIL_SCENARIO, MSR_HIL_NO_RT)."""

    def __init__(self, law="python", uses_lvdt=False, adapts=False, signals=True):
        opts = MsrOpenOptions(MSR_CONTRACT_VERSION, 0 if signals else MSR_OPEN_NO_SIGNALS,
                              law.encode(), int(uses_lvdt), int(adapts))
        h = ctypes.c_void_p()
        _check(library.msr_open(ctypes.byref(opts), ctypes.byref(h)), "msr_open")
        self._h = h
        self.frame = MsrSensorFrame()
        self.tick = MsrTick()
        self._tick_ref = ctypes.byref(self.tick)
        self._frame_ref = ctypes.byref(self.frame)
        self._tau = (ctypes.c_double * 2)()
        self.telemetry = MsrControllerTelemetry()
        self._tel_ref = ctypes.byref(self.telemetry)
        self.period_s = library.msr_period_s(h)
        self.realtime = library.msr_mode(h) == MSR_MODE_REALTIME
        lim = (ctypes.c_double * 2)()
        _check(library.msr_torque_limit(h, lim), "msr_torque_limit")
        self.torque_limit = (lim[0], lim[1])

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def config(self, path, default=None):
        """The number at ``path`` in the run's scenario (``controller.pd.kp[0]``), or
        ``default`` (if given) where nothing is there."""
        out = ctypes.c_double()
        r = library.msr_config_f64(self._h, path.encode(), ctypes.byref(out))
        if r != MSR_OK:
            if default is not None:
                return default
            _check(r, "msr_config_f64")
        return out.value

    @property
    def scenario_path(self):
        """The run's resolved scenario file (read your own table from it with tomllib)."""
        return library.msr_scenario_path(self._h).decode()

    def apply_rt(self):
        """The scenario's real-time settings for the controller (reported to the bench)."""
        _check(library.msr_apply_rt(self._h), "msr_apply_rt")

    def wait_for_plant(self, timeout_s=10.0):
        """Waits for the plant's first frame (clearing latched amplifiers in realtime):
        MSR_OK or MSR_INTERRUPTED."""
        return _check(library.msr_wait_for_plant(self._h, timeout_s), "msr_wait_for_plant")

    def wait_period(self):
        """Realtime: sleeps to the next absolute deadline. Lockstep: returns at once.
        Returns the period's number since the first deadline (``self.tick.index``, the
        backward differences' clock; 0 in lockstep)."""
        library.msr_wait_period(self._h, self._tick_ref)
        return self.tick.index

    def read(self):
        """Reads the registers at the read instant into ``self.frame``: MSR_FRESH,
        MSR_HELD, or a stop code (>= MSR_END) to pass to :meth:`stop`."""
        return _check(library.msr_read(self._h, self._frame_ref), "msr_read")

    def decode(self):
        """The last frame decoded: joint angles (rad, not unwrapped) and mass position (m)."""
        f = self.frame
        q = (library.msr_counts_to_angle(f.resolver_counts[0]),
             library.msr_counts_to_angle(f.resolver_counts[1]))
        xm = library.msr_lvdt_to_position(f.lvdt_code)
        return (_np.array(q) if _np is not None else q), xm

    def registers(self):
        """The last frame's registers as a dict (NumPy arrays where NumPy is installed)."""
        f = self.frame
        arr = (lambda v, t: _np.array(v, dtype=t)) if _np is not None else (lambda v, t: tuple(v))
        return {
            "seq": f.header.seq, "sample_ns": f.sample_ns, "plant_time_ns": f.plant_time_ns,
            "resolver_counts": arr(f.resolver_counts, "uint32"),
            "amp_status": arr(f.amp_status, "uint32"), "board_flags": f.board_flags,
            "lvdt_code": f.lvdt_code, "read_flags": f.read_flags,
        }

    def send(self, torque, enable=True, telemetry=True):
        """Sends the cycle's command (``torque``: 2 N*m, after your saturation) and its
        telemetry: ``self.telemetry`` as you filled it (``telemetry=True``), or a basic
        record (``False``)."""
        self._tau[0] = torque[0]
        self._tau[1] = torque[1]
        _check(library.msr_send(self._h, self._tau, 1 if enable else 0,
                                self._tel_ref if telemetry else None), "msr_send")

    def counts(self):
        """The run's counts: late and old-window reads, send errors, commands, cycles,
        overruns."""
        c = MsrCounts()
        _check(library.msr_counts(self._h, ctypes.byref(c)), "msr_counts")
        return {name: getattr(c, name) for name, _ in MsrCounts._fields_}

    def stop(self, reason=MSR_OK):
        """Stops: FINAL command (zero torque, amplifiers disabled), the stop event.
        ``reason``: the stop code :meth:`read` returned, or MSR_OK."""
        _check(library.msr_stop(self._h, reason), "msr_stop")

    def close(self):
        """Stops (if :meth:`stop` was not called) and frees the client."""
        if self._h:
            library.msr_close(self._h)
            self._h = None


__all__ += ["MSR_END"]
