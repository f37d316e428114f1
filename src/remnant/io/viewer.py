"""Rerun view of a run: a recording file, a spawned viewer, or a stream to a running viewer.

Entities (timelines ``slot`` = sequence, and ``time`` = mirror time in seconds, ``(slot + 1) * tau``;
the viewer opens on ``time``, the one timeline on which every panel has data)::

    /info                 TextDocument (static): array, scenario, versions, what was reduced
    /residual/rms         Scalars per slot: RMS of the measured errors over all channels [nm]
    /residual/max_abs     Scalars per slot: max |e| [nm]
    /residual/true_rms, /residual/true_max_abs   with the wavefront sensor, whose errors are estimates:
                          the true errors beside them (true remnant - target) [nm]
    /residual_log10/rms, /residual_log10/max_abs   the same as log10(nm) (Rerun has no log axis),
                          so that convergence far below the first errors stays visible
    /converged            Scalars per slot: channels within tolerance
    /drivers/channel      Scalars per slot, one series per driver: channel pulsed (NaN = idle)
    /drivers/w            Scalars per slot, one series per driver: pulse amplitude [V]
    /traces/u, /traces/y  Scalars on ``time``, one series per traced channel [V], [nm]
    /mirror/target        Image (static): target height map, diverging colours
    /mirror/surface       Image at each snapshot: height map (same colour scale as the target)
    /mirror/residual      Image at each snapshot: surface - target, symmetric-log colours
    /mirror/residual_scale, /mirror/surface_scale  colour bars (images with labelled ticks) [nm]
    /mirror/actuators     Points2D at each snapshot, in image pixel coordinates, coloured by error
    /mirror/channel_error BarChart at each snapshot: remnant - target per channel [nm]
    /summary              TextDocument at the end

Large mirrors are reduced so that a recording of 10^6 channels still opens (and ``/info`` says
what was reduced): above :data:`MAX_DRIVER_SERIES` drivers, ``/drivers/channel`` becomes one
series, the number of pulsing drivers, and ``/drivers/w`` three, the min, median and max of the
amplitudes; above :data:`MAX_CHANNEL_MARKS` channels, only the :data:`WORST_CHANNELS` channels of
largest |e| are marked and charted (sorted, largest first); images wider or taller than
:data:`MAX_IMAGE_SIDE` pixels are block-averaged down to it.

A ``.rrd`` is written under ``FILE.rrd.partial`` and renamed to ``FILE.rrd`` only once it is
complete (flushed, disconnected, its footer on disk); an interrupted or failed write keeps the
``.partial`` name.

Everything per slot goes through ``send_columns`` (one call per block and entity), never one
``log`` call per channel per slot. The viewer is not ``critical``: under
:class:`~remnant.io.observers.Broadcast` its failures warn and drop it, and the run goes on.
"""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import warnings
from urllib.parse import urlparse

import numpy as np

from ..errors import InputError
from .observers import NullObserver, RunInfo, RunSummary, SlotBlock, Snapshot, Traces

__all__ = ["RerunViewer", "replay", "default_blueprint", "diverging_rgba", "display_available",
           "DEFAULT_URL", "DEFAULT_TIMELINE", "MAX_DRIVER_SERIES", "MAX_CHANNEL_MARKS", "WORST_CHANNELS",
           "MAX_IMAGE_SIDE", "PARTIAL_SUFFIX"]

DEFAULT_PORT = 9876
DEFAULT_URL = f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
#: the timeline the viewer opens on: every panel (slot series, snapshots, traces) has data on it
DEFAULT_TIMELINE = "time"
#: above this many drivers, driver activity is logged as summary series, not one series per driver
MAX_DRIVER_SERIES = 64
#: above this many channels, only the WORST_CHANNELS channels of largest |e| are marked and charted
MAX_CHANNEL_MARKS = 16384
WORST_CHANNELS = 1024
#: images are block-averaged down to at most this many pixels a side
MAX_IMAGE_SIDE = 512
#: a .rrd is written under this suffix and renamed when complete
PARTIAL_SUFFIX = ".partial"
_RRD_FOOTER = b"FOOT"  # the last bytes of a complete .rrd hold the footer magic ("RRF2FOOT" + version)

# a blue - white - red diverging map (ColorBrewer RdBu, reversed), 11 stops
_RDBU = np.array([[5, 48, 97], [33, 102, 172], [67, 147, 195], [146, 197, 222], [209, 229, 240],
                  [247, 247, 247], [253, 219, 199], [244, 165, 130], [214, 96, 77], [178, 24, 43],
                  [103, 0, 31]], dtype=np.float64)


def colour_tolerance(scenario) -> float:
    """The tolerance ``tol_nm`` of a run's scenario (1.0 when it has none): the knee of the error colours."""
    tol = scenario.get("tol_nm") if isinstance(scenario, dict) else None
    return float(tol) if isinstance(tol, (int, float)) and not isinstance(tol, bool) and tol > 0 else 1.0


def diverging_rgba(values, scale: float, log_tol: float | None = None) -> np.ndarray:
    """RGBA uint8 colours of signed ``values``: blue < 0 < red, saturating at ``+-scale``.

    With ``log_tol`` the mapping is symmetric-logarithmic (``|v| <= log_tol`` stays near
    white, and every decade up to ``scale`` gets the same share of the map). NaN is transparent.
    """
    v = np.asarray(values, dtype=np.float64)
    scale = float(scale) if np.isfinite(scale) and scale > 0 else 1.0
    if log_tol:
        t = np.sign(v) * np.log1p(np.abs(v) / log_tol) / np.log1p(scale / log_tol)
    else:
        t = v / scale
    t = np.clip(np.nan_to_num(t, nan=0.0), -1.0, 1.0)
    pos = (t + 1.0) * 0.5 * (len(_RDBU) - 1)
    i = np.clip(np.floor(pos).astype(np.int64), 0, len(_RDBU) - 2)
    f = (pos - i)[..., None]
    rgb = _RDBU[i] * (1 - f) + _RDBU[i + 1] * f
    out = np.empty(v.shape + (4,), dtype=np.uint8)
    out[..., :3] = np.round(rgb).astype(np.uint8)
    out[..., 3] = np.where(np.isnan(v), 0, 255)
    return out


def _ticks(scale: float, log_tol: float | None) -> list[float]:
    """Tick values of a colour bar: 0, +-scale, and (symmetric-log) the decades of log_tol up to scale."""
    mags = [scale]
    if log_tol and scale > log_tol:
        k = math.floor(math.log10(log_tol))
        while 10.0 ** k < scale and len(mags) < 8:
            if 10.0 ** k >= log_tol:
                mags.append(10.0 ** k)
            k += 1
    mags = sorted(set(mags))
    return [-m for m in reversed(mags)] + [0.0] + mags


def _downsample(img: np.ndarray, step: int) -> np.ndarray:
    """Block mean of a 2-D array over ``step x step`` blocks, ignoring NaN (all-NaN blocks stay NaN)."""
    if step <= 1:
        return img
    h, w = img.shape
    H, W = -(-h // step), -(-w // step)
    pad = np.full((H * step, W * step), np.nan)
    pad[:h, :w] = img
    blocks = pad.reshape(H, step, W, step)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # mean of an all-NaN block
        return np.nanmean(blocks, axis=(1, 3))


def _log10_nm(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(v > 0, np.log10(np.maximum(v, 1e-300)), np.nan)


def _footer_ok(path: str) -> bool:
    """Whether a .rrd file ends with its footer (what ``rerun rrd verify`` misses on a cut file)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(size - 16, 0))
            return _RRD_FOOTER in f.read()
    except OSError:
        return False


def display_available() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _normalize_url(url: str) -> str:
    url = url.strip()
    if "://" not in url:
        url = f"rerun+http://{url}"
        if urlparse(url.replace("rerun+", "", 1)).path in ("", "/"):
            url = url.rstrip("/") + "/proxy"
    return url


def _reachable(url: str, timeout_s: float) -> tuple[bool, str]:
    """Whether something accepts TCP connections at the URL's host and port (bounded wait)."""
    p = urlparse(url.replace("rerun+", "", 1))
    host = p.hostname or "127.0.0.1"
    port = p.port or (443 if p.scheme == "https" else DEFAULT_PORT)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True, ""
    except OSError as exc:
        return False, f"{host}:{port}: {exc.strerror or exc}"


def default_blueprint(traced: bool = True, reduced_drivers: bool = False, worst: int | None = None):
    """The default layout: height map and per-channel error | residual, converged, drivers | u, y.

    It opens on the ``time`` timeline (:data:`DEFAULT_TIMELINE`), where every panel has data, and
    shows the residual on a log10 scale first (the linear one is the second tab).
    ``reduced_drivers`` and ``worst`` name the panels of a reduced recording (see the module).
    """
    import rerun.blueprint as rrb

    bars = (f"Worst {worst} channels: remnant - target [nm], largest |e| first" if worst
            else "Per-channel error: remnant - target [nm]")
    mirror = rrb.Vertical(
        rrb.Tabs(
            rrb.Spatial2DView(name="Height map [nm]", origin="/mirror",
                              contents=["/mirror/surface", "/mirror/actuators", "/mirror/surface_scale/**"]),
            rrb.Spatial2DView(name="Residual (surface - target) [nm]", origin="/mirror",
                              contents=["/mirror/residual", "/mirror/actuators", "/mirror/residual_scale/**"]),
            rrb.Spatial2DView(name="Target [nm]", origin="/mirror",
                              contents=["/mirror/target", "/mirror/surface_scale/**"]),
        ),
        rrb.BarChartView(name=bars, origin="/mirror/channel_error"),
        row_shares=[3, 2],
    )
    if reduced_drivers:
        drivers = rrb.Tabs(rrb.TimeSeriesView(name="Pulsing drivers", origin="/drivers/channel"),
                           rrb.TimeSeriesView(name="Driver amplitudes w: min, median, max [V]", origin="/drivers/w"))
    else:
        drivers = rrb.Tabs(rrb.TimeSeriesView(name="Driver activity: channel", origin="/drivers/channel"),
                           rrb.TimeSeriesView(name="Driver activity: w [V]", origin="/drivers/w"))
    series = rrb.Vertical(
        rrb.Tabs(rrb.TimeSeriesView(name="Residual RMS and max |e| [log10 nm]", origin="/residual_log10"),
                 rrb.TimeSeriesView(name="Residual RMS and max |e| [nm]", origin="/residual")),
        rrb.TimeSeriesView(name="Converged channels", origin="/converged"),
        drivers,
    )
    columns = [mirror, series]
    if traced:
        columns.append(rrb.Vertical(rrb.TimeSeriesView(name="u(t) of traced channels [V]", origin="/traces/u"),
                                    rrb.TimeSeriesView(name="y(t) of traced channels [nm]", origin="/traces/y")))
    return rrb.Blueprint(rrb.Horizontal(*columns, column_shares=[2, 2, 2][:len(columns)]),
                         rrb.TimePanel(timeline=DEFAULT_TIMELINE), collapse_panels=False)


class RerunViewer(NullObserver):
    """Shows a run in Rerun. Not critical: a failure must never end the run.

    Parameters
    ----------
    rrd : path, optional
        Save the recording to this ``.rrd`` file (no viewer needed); open it later with
        ``rerun FILE.rrd``.
    spawn : bool
        Start the viewer that ships with rerun-sdk, only when ``DISPLAY`` or ``WAYLAND_DISPLAY``
        is set; otherwise warn (and keep writing ``rrd`` if given).
    connect : str, optional
        Stream to a running viewer, e.g. ``rerun+http://127.0.0.1:9876/proxy`` or ``host:port``.
        An unreachable viewer is detected within ``connect_timeout_s``; then it warns and goes on.
    recording_id : str, optional
        Shared id, so recordings of parts of one run (other processes) merge in the viewer.
    decimate : int
        Keep every ``decimate``-th slot of the per-slot series (1 = all).
    """

    critical = False

    def __init__(self, rrd=None, spawn: bool = False, connect: str | None = None,
                 recording_id: str | None = None, application_id: str = "remnant",
                 connect_timeout_s: float = 1.0, flush_timeout_s: float = 5.0, decimate: int = 1):
        import rerun as rr

        self.rrd = os.fspath(rrd) if rrd is not None else None
        self.flush_timeout_s = float(flush_timeout_s)
        self.decimate = int(decimate)
        if self.decimate < 1:
            raise InputError(f"RerunViewer decimate must be >= 1, got {decimate}")
        self.url = None
        self.messages: list[str] = []
        self._info: RunInfo | None = None
        self._last_slot = None
        self.closed = False
        if self.rrd is not None:
            folder = os.path.dirname(os.path.abspath(self.rrd))
            if not os.path.isdir(folder):
                raise InputError(f"cannot write {self.rrd}: folder {folder} does not exist")
            if not os.access(folder, os.W_OK):
                raise PermissionError(f"cannot write {self.rrd}: folder {folder} is not writable")
        rerun_off = os.environ.get("RERUN", "").strip().lower() in ("off", "0", "false", "no")
        if rerun_off:
            self._warn(f"RERUN={os.environ['RERUN']} is set in the environment: rerun records nothing "
                       f"(no .rrd file is written, no viewer gets data); unset RERUN to record")
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id)
        sinks = []
        self.partial = self.rrd + PARTIAL_SUFFIX if self.rrd is not None else None
        if self.rrd is not None:
            sinks.append(rr.FileSink(self.partial))
        url = None
        if spawn:
            if display_available():
                try:
                    self.rec.spawn(port=DEFAULT_PORT, connect=False)
                    url = DEFAULT_URL
                except Exception as exc:  # e.g. no viewer binary
                    self._warn(f"could not spawn the Rerun viewer ({exc})")
            else:
                hint = (f"open the recording later with `rerun {self.rrd}`" if self.rrd
                        else "save a recording with --rrd FILE.rrd and open it with `rerun FILE.rrd`")
                self._warn(f"no display (DISPLAY and WAYLAND_DISPLAY are unset): not spawning the Rerun viewer; {hint}")
        if connect:
            url = _normalize_url(connect)
        if url is not None:
            ok, why = _reachable(url, connect_timeout_s)
            if ok:
                sinks.append(rr.GrpcSink(url))
                self.url = url
            else:
                self._warn(f"no Rerun viewer reachable at {url} ({why}); going on without it"
                           + (f" (still saving {self.rrd})" if self.rrd else ""))
        self.enabled = bool(sinks) and self.rec.is_enabled()
        self._sinks = sinks  # set in start(), once the size of the mirror (and so the blueprint) is known
        self.complete = False  # the .rrd is whole and under its final name
        if sinks and not self.enabled and not rerun_off:
            self._warn("rerun is disabled for this process: the viewer records nothing")

    def _warn(self, msg: str) -> None:
        self.messages.append(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=3)

    # -- Observer -------------------------------------------------------------------------------
    def start(self, info: RunInfo) -> None:
        import rerun as rr

        self._info = info
        if not self.enabled:
            return
        rec = self.rec
        H, W = len(info.pixel_y_mm), len(info.pixel_x_mm)
        self._step = max(1, -(-max(H, W) // MAX_IMAGE_SIDE))
        h, w = -(-H // self._step), -(-W // self._step)
        self._reduce_drivers = info.drivers > MAX_DRIVER_SERIES
        self._worst = WORST_CHANNELS if info.channels > MAX_CHANNEL_MARKS else None
        rec.set_sinks(*self._sinks, default_blueprint=default_blueprint(
            traced=len(info.traced_channels) > 0, reduced_drivers=self._reduce_drivers, worst=self._worst))
        target = np.asarray(info.target_surface, dtype=np.float64)
        finite = target[np.isfinite(target)]
        self._surface_scale = float(np.abs(finite).max()) if finite.size and np.abs(finite).max() > 0 else 1.0
        tr = np.asarray(info.target_remnant, dtype=np.float64)
        self._error_scale = float(np.abs(tr).max()) if tr.size and np.abs(tr).max() > 0 else 1.0
        self._tol = colour_tolerance(info.scenario)
        # actuator positions in (reduced) image pixel coordinates, so that they overlay the height map
        px = np.interp(info.positions_mm[:, 0], info.pixel_x_mm, np.arange(W, dtype=np.float64))
        py = np.interp(info.positions_mm[:, 1], info.pixel_y_mm, np.arange(H, dtype=np.float64))
        self._pix = np.stack([px + 0.5, py + 0.5], axis=1) / self._step
        pitch = np.median(np.diff(info.pixel_x_mm)) if W > 1 else 1.0
        self._radius = float(max(0.5, 0.25 / max(pitch, 1e-12) if pitch > 0 else 0.5)) / self._step
        reduced = []
        if self._step > 1:
            reduced.append(f"images block-averaged {self._step} x {self._step} ({W} x {H} -> {w} x {h} pixels)")
        if self._reduce_drivers:
            reduced.append(f"{info.drivers} drivers > {MAX_DRIVER_SERIES}: driver activity as the number of pulsing "
                           f"drivers and the min/median/max amplitude per slot")
        if self._worst:
            reduced.append(f"{info.channels} channels > {MAX_CHANNEL_MARKS}: only the {self._worst} channels of "
                           f"largest |e| are marked and charted")
        text = (f"# remnant run\n\n* array: **{info.array_name}**, {info.channels} channels, {info.drivers} drivers\n"
                f"* tau = {info.tau_s:g} s, seed {info.seed}\n"
                f"* traced channels: {list(map(int, info.traced_channels))}\n"
                f"* colours: height map and target linear to +-{self._surface_scale:.4g} nm; residual and actuators "
                f"symmetric-log, white within +-{self._tol:g} nm (the tolerance)\n"
                + "".join(f"* reduced recording: {r}\n" for r in reduced) + "\n"
                f"## scenario\n```json\n{json.dumps(info.scenario, indent=2, default=str)}\n```\n\n"
                f"## versions\n```json\n{json.dumps(info.versions, indent=2, default=str)}\n```\n")
        rec.log("/info", rr.TextDocument(text, media_type="text/markdown"), static=True)
        rec.log("/mirror/target", rr.Image(diverging_rgba(_downsample(target, self._step), self._surface_scale)),
                static=True)
        self._colour_bar("/mirror/surface_scale", self._surface_scale, None, w, h)
        self._colour_bar("/mirror/residual_scale", self._surface_scale, self._tol, w, h)
        for root, unit in (("/residual", "nm"), ("/residual_log10", "log10 nm")):
            rec.log(f"{root}/rms", rr.SeriesLines(names=f"RMS e [{unit}]", colors=[31, 119, 180]), static=True)
            rec.log(f"{root}/max_abs", rr.SeriesLines(names=f"max |e| [{unit}]", colors=[214, 39, 40]), static=True)
        rec.log("/converged", rr.SeriesLines(names="converged channels"), static=True)
        if self._reduce_drivers:
            rec.log("/drivers/channel", rr.SeriesLines(names="pulsing drivers"), static=True)
            rec.log("/drivers/w", rr.SeriesLines(names=["min w", "median w", "max w"]), static=True)
        else:
            names = [f"driver {j}" for j in range(info.drivers)]
            rec.log("/drivers/channel", rr.SeriesPoints(names=names, marker_sizes=[1.0] * info.drivers), static=True)
            rec.log("/drivers/w", rr.SeriesPoints(names=names, marker_sizes=[1.0] * info.drivers), static=True)

    def _colour_bar(self, path: str, scale: float, log_tol: float | None, w: int, h: int) -> None:
        """A colour bar under the map (static): the colours of -scale..+scale with labelled ticks [nm]."""
        import rerun as rr

        n = 256
        x = np.linspace(-1.0, 1.0, n)
        if log_tol:  # invert the symmetric-log map, so that the bar shows what each colour means
            v = np.sign(x) * log_tol * np.expm1(np.abs(x) * np.log1p(scale / log_tol))
        else:
            v = x * scale
        bar = np.repeat(diverging_rgba(v, scale, log_tol=log_tol)[None, :, :], 8, axis=0)
        sx = max(w, 1) / n
        self.rec.log(path, rr.Transform3D(translation=[0.0, h + 2.0, 0.0], scale=[sx, max(h, 8) / 64.0, 1.0]),
                     rr.Image(bar), static=True)
        ticks = _ticks(scale, log_tol)
        if log_tol:
            pos = [(math.copysign(math.log1p(abs(t) / log_tol) / math.log1p(scale / log_tol), t) + 1) * n / 2
                   for t in ticks]
        else:
            pos = [(t / scale + 1) * n / 2 for t in ticks]
        self.rec.log(f"{path}/ticks", rr.Points2D([[p, 10.0] for p in pos], labels=[f"{t:+.3g} nm" for t in ticks],
                                                  radii=0.5, show_labels=True), static=True)

    def _indexes(self, slot):
        import rerun as rr

        slot = np.asarray(slot, dtype=np.int64)
        return [rr.TimeColumn("slot", sequence=slot),
                rr.TimeColumn("time", duration=(slot + 1).astype(np.float64) * float(self._info.tau_s))]

    def slots(self, block: SlotBlock) -> None:
        import rerun as rr

        if not self.enabled or len(block) == 0:
            return
        self._last_slot = int(block.slot[-1])
        keep = slice(None)
        if self.decimate > 1:
            keep = np.flatnonzero(np.asarray(block.slot) % self.decimate == 0)
            if keep.size == 0:
                return
        idx = self._indexes(np.asarray(block.slot)[keep])
        send = self.rec.send_columns
        send("/residual/rms", indexes=idx,
             columns=rr.Scalars.columns(scalars=np.asarray(block.rms_error, dtype=np.float64)[keep]))
        send("/residual/max_abs", indexes=idx,
             columns=rr.Scalars.columns(scalars=np.asarray(block.max_abs_error, dtype=np.float64)[keep]))
        send("/residual_log10/rms", indexes=idx,
             columns=rr.Scalars.columns(scalars=_log10_nm(np.asarray(block.rms_error)[keep])))
        send("/residual_log10/max_abs", indexes=idx,
             columns=rr.Scalars.columns(scalars=_log10_nm(np.asarray(block.max_abs_error)[keep])))
        if block.true_rms_error is not None:  # the wavefront sensor: the true errors beside the estimated ones
            for name, a in (("true_rms", block.true_rms_error), ("true_max_abs", block.true_max_abs_error)):
                a = np.asarray(a, dtype=np.float64)[keep]
                send(f"/residual/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=a))
                send(f"/residual_log10/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=_log10_nm(a)))
        send("/converged", indexes=idx,
             columns=rr.Scalars.columns(scalars=np.asarray(block.converged, dtype=np.float64)[keep]))
        ch = np.asarray(block.channel)[keep].astype(np.float64)
        ch[ch < 0] = np.nan
        w = np.asarray(block.w, dtype=np.float64)[keep]
        if self._reduce_drivers:
            w = np.where(np.isnan(ch), np.nan, w)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a slot in which no driver pulsed
                stats = np.stack([np.nanmin(w, axis=1), np.nanmedian(w, axis=1), np.nanmax(w, axis=1)], axis=1)
            send("/drivers/channel", indexes=idx,
                 columns=rr.Scalars.columns(scalars=np.isfinite(ch).sum(axis=1).astype(np.float64)))
            send("/drivers/w", indexes=idx, columns=rr.Scalars.columns(scalars=stats))
        else:
            send("/drivers/channel", indexes=idx, columns=rr.Scalars.columns(scalars=ch))
            send("/drivers/w", indexes=idx, columns=rr.Scalars.columns(scalars=w))

    def snapshot(self, snap: Snapshot) -> None:
        import rerun as rr

        if not self.enabled:
            return
        info, rec = self._info, self.rec
        slot = int(snap.slot)
        rec.set_time("slot", sequence=slot)
        rec.set_time("time", duration=(slot + 1) * float(info.tau_s))
        surf = np.asarray(snap.surface, dtype=np.float64)
        res = _downsample(surf - info.target_surface, self._step)
        rec.log("/mirror/surface", rr.Image(diverging_rgba(_downsample(surf, self._step), self._surface_scale)))
        rec.log("/mirror/residual", rr.Image(diverging_rgba(res, self._surface_scale, log_tol=self._tol)))
        err = np.asarray(snap.remnant, dtype=np.float64) - np.asarray(info.target_remnant, dtype=np.float64)
        self._log_errors(err)

    def _log_errors(self, err) -> None:
        import rerun as rr

        err = np.asarray(err, dtype=np.float64)
        idx = np.arange(len(err))
        if self._worst:
            mag = np.nan_to_num(np.abs(err), nan=-1.0)
            idx = np.argpartition(-mag, self._worst - 1)[:self._worst]
            idx = idx[np.argsort(-mag[idx], kind="stable")]
        e = err[idx]
        colors = diverging_rgba(e, self._error_scale, log_tol=self._tol)
        labels = [f"{i}: {v:+.3g} nm" for i, v in zip(idx, e, strict=True)] if len(e) <= 256 or self._worst else None
        self.rec.log("/mirror/actuators", rr.Points2D(self._pix[idx], colors=colors, radii=self._radius,
                                                      labels=labels, show_labels=False))
        self.rec.log("/mirror/channel_error", rr.BarChart(e))

    def traces(self, tr: Traces) -> None:
        import rerun as rr

        if not self.enabled:
            return
        t = np.asarray(tr.t_s, dtype=np.float64)
        if t.size == 0:
            return
        idx = [rr.TimeColumn("time", duration=t)]
        names = [f"channel {int(c)}" for c in tr.channels]
        self.rec.log("/traces/u", rr.SeriesLines(names=names), static=True)
        self.rec.log("/traces/y", rr.SeriesLines(names=names), static=True)
        self.rec.send_columns("/traces/u", indexes=idx,
                              columns=rr.Scalars.columns(scalars=np.asarray(tr.u, dtype=np.float64).T))
        self.rec.send_columns("/traces/y", indexes=idx,
                              columns=rr.Scalars.columns(scalars=np.asarray(tr.y, dtype=np.float64).T))

    def finish(self, summary: RunSummary) -> None:
        import rerun as rr

        if not self.enabled:
            return
        info, rec = self._info, self.rec
        last = self._last_slot if self._last_slot is not None else max(int(summary.slots) - 1, 0)
        rec.set_time("slot", sequence=last)
        rec.set_time("time", duration=(last + 1) * float(info.tau_s))
        self._log_errors(np.asarray(summary.error, dtype=np.float64))
        rows = "\n".join(f"| {k} | {v} |" for k, v in summary.scalars().items())
        rec.log("/summary", rr.TextDocument(f"# run summary\n\n| | |\n|---|---|\n{rows}\n",
                                            media_type="text/markdown"))

    def close(self) -> None:
        """Flush and disconnect (writes the .rrd footer), then give the .rrd its final name.

        Never raises and never hangs: the flush waits at most ``flush_timeout_s``, and so does the
        disconnect (it runs on a helper thread that is abandoned if it does not return, as it may
        not when the disk is full). A recording that is not known to be whole keeps its
        ``.partial`` name, with a warning that says so.
        """
        if self.closed:
            return
        self.closed = True
        if not self.enabled:
            return
        ok = True
        try:
            self.rec.flush(timeout_sec=self.flush_timeout_s)
        except Exception as exc:
            ok = False
            self._warn(f"Rerun flush failed ({exc}); the viewer may miss the end of the run")
        errors: list[BaseException] = []

        def disconnect():
            try:
                self.rec.disconnect()
            except Exception as exc:  # reported below
                errors.append(exc)

        t = threading.Thread(target=disconnect, name="rerun-disconnect", daemon=True)
        t.start()
        t.join(self.flush_timeout_s)
        if t.is_alive() or errors:
            ok = False
            why = f"it did not end within {self.flush_timeout_s:g} s" if t.is_alive() else str(errors[0])
            self._warn(f"Rerun disconnect failed ({why})")
        if self.partial is None:
            return
        if ok and _footer_ok(self.partial):
            try:
                os.replace(self.partial, self.rrd)
                self.complete = True
            except OSError as exc:
                self._warn(f"could not rename {self.partial} to {self.rrd} ({exc})")
        else:
            self._warn(f"the recording is incomplete (the disk may be full): it stays under {self.partial}")


def replay(store_path, viewer, rows: int | None = None) -> int:
    """Send a Zarr run store's events into ``viewer`` (any Observer) in protocol order.

    Snapshots are sent right after the slot block that contains them. Does not close the
    viewer. Returns the number of slots replayed.
    """
    from .record import open_run

    store = open_run(store_path)
    viewer.start(store.run_info())
    snaps = list(store.snapshots())
    n = 0
    for block in store.slot_blocks(rows):
        viewer.slots(block)
        n += len(block)
        last = int(block.slot[-1])
        while snaps and snaps[0].slot <= last:
            viewer.snapshot(snaps.pop(0))
    for s in snaps:
        viewer.snapshot(s)
    tr = store.traces()
    if tr is not None:
        viewer.traces(tr)
    summary = store.run_summary()
    if summary is not None:
        viewer.finish(summary)
    return n
