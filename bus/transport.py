"""Choose a transport by one setting; record and replay the bus.

Transport URLs (``open_bus`` / ``parse_bus_url``)::

    zenoh                                   channel "twinrig", loopback rendezvous
    zenoh:<channel>                         another channel (key prefix)
    zenoh:<channel>?listen=<ep>[,<ep>...]   listen on these endpoints
    zenoh:<channel>?connect=<ep>[,<ep>...]  connect to these endpoints
    zenoh:<channel>?mode=client&connect=tcp/127.0.0.1:7447   through a router
    zenoh:<channel>?mode=client&connect=...&auth=<file>     user:password in <file>
    zenoh:<channel>?mode=client&connect=tls/<host>:7447&tls_ca=<ca.pem>   TLS to a router
        ...&tls_cert=<cert.pem>&tls_key=<key.pem>   this bus's certificate (mutual TLS)
    socketcan:<ifname>                      Linux SocketCAN, e.g. socketcan:vcan0, socketcan:can0
    virtual                                 python-can in-process bus, channel "twinrig"
    virtual:<channel>

``<ep>`` is a Zenoh endpoint such as ``tcp/127.0.0.1:7450``; ``listen`` and
``connect`` may also be repeated. ``zenoh?listen=...`` (no channel) uses the
default channel. Keyword arguments of :func:`open_bus` go to the bus
constructor (``receive_own_messages``, ``can_filters``, ...) and override
the URL.

Recording: :func:`open_recorder` writes every frame a bus receives with
python-can's writers (format from the suffix: ``.blf`` Vector BLF, ``.log``
candump ``-l`` format, which ``cantools decode`` reads; any other suffix that
``can.Logger`` knows also works), flushing at least every 100 ms so a
crashed run still leaves a usable file. Because a bus does not receive its
own frames, record with a bus of its own (``open_recorder(path,
bus=open_bus(url))``) to capture every process's traffic. :func:`replay`
plays a recording back into a bus with its original timing.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import can
from can.io.generic import MessageWriter

from bus.faults import FaultConfig, FaultyBus
from bus.zenoh_bus import DEFAULT_CHANNEL

VALID_FORMS = (
    "zenoh",
    "zenoh:<channel>",
    "zenoh:<channel>?listen=tcp/127.0.0.1:<port>&connect=tcp/127.0.0.1:<port>&mode=peer|client"
    "&auth=<user:password file>&tls_ca=<CA certificate, PEM>&tls_cert=<PEM>&tls_key=<PEM>",
    "socketcan:<ifname> (e.g. socketcan:vcan0, socketcan:can0)",
    "virtual",
    "virtual:<channel>",
)
_ZENOH_PARAMS = ("listen", "connect", "mode", "auth", "tls_ca", "tls_cert", "tls_key")
_IFNAME = re.compile(r"^[A-Za-z0-9_.\-]{1,15}$")
_CHANNEL = re.compile(r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$")


@dataclass(frozen=True)
class BusSpec:
    """A parsed transport URL: python-can ``interface``, ``channel`` and options."""

    interface: str
    channel: str
    options: Mapping[str, Any] = field(default_factory=dict)

    def kwargs(self) -> dict[str, Any]:
        return {"interface": self.interface, "channel": self.channel, **self.options}


def _invalid(url: str, why: str) -> ValueError:
    return ValueError(f"invalid transport {url!r}: {why}; valid forms: {' | '.join(VALID_FORMS)}")


def parse_bus_url(url: str) -> BusSpec:
    """Parse a transport URL (see the module docstring); ``ValueError`` otherwise."""
    text = url.strip()
    base, sep, query = text.partition("?")
    scheme, _, channel = base.partition(":")
    scheme = scheme.lower()
    if scheme == "socketcan":
        if sep:
            raise _invalid(url, "socketcan takes no parameters")
        if not _IFNAME.match(channel):
            raise _invalid(url, "socketcan needs an interface name, e.g. socketcan:vcan0")
        return BusSpec("socketcan", channel)
    if scheme == "virtual":
        if sep:
            raise _invalid(url, "virtual takes no parameters")
        channel = channel or DEFAULT_CHANNEL
        if not _CHANNEL.match(channel):
            raise _invalid(url, f"bad channel name {channel!r}")
        return BusSpec("virtual", channel)
    if scheme == "zenoh":
        channel = channel or DEFAULT_CHANNEL
        if not _CHANNEL.match(channel):
            raise _invalid(url, f"bad channel name {channel!r} (letters, digits, _.- and /)")
        options: dict[str, Any] = {}
        for part in filter(None, query.split("&")):
            key, eq, value = part.partition("=")
            if key not in _ZENOH_PARAMS or not eq or not value:
                raise _invalid(url, f"unknown or empty zenoh parameter {part!r}")
            if key == "mode":
                if value not in ("peer", "client"):
                    raise _invalid(url, f"mode must be peer or client, got {value!r}")
                options["mode"] = value
            elif key in ("auth", "tls_ca", "tls_cert", "tls_key"):
                options[key] = value
            else:
                endpoints = [e for e in value.split(",") if e]
                if any("/" not in e for e in endpoints):
                    raise _invalid(url, f"{key} endpoints look like tcp/127.0.0.1:7450")
                options.setdefault(key, []).extend(endpoints)
        return BusSpec("zenoh", channel, options)
    raise _invalid(url, f"unknown transport {scheme!r}" if scheme else "empty transport")


def open_bus(url: str, *, faults: FaultConfig | None = None,
             fault_clock: Callable[[], float] | None = None, **kw: Any) -> can.BusABC:
    """Open the bus a transport URL names; ``kw`` overrides URL options.

    ``faults``: wrap it in :class:`bus.faults.FaultyBus` (any transport: Zenoh,
    vcan, a real bus), its rule windows timed by ``fault_clock`` (default
    ``time.monotonic``)."""
    spec = parse_bus_url(url)
    try:
        bus = can.Bus(**(spec.kwargs() | kw))
    except OSError as exc:
        # e.g. no such interface, or a kernel without CAN (errno 97)
        raise can.CanInitializationError(f"{url}: {exc.strerror or exc}") from exc
    if faults is None:
        return bus
    return FaultyBus(bus, faults, clock=fault_clock or time.monotonic)


# --------------------------------------------------------------------------- recording


class Recorder(can.Listener):
    """A python-can listener that writes frames to a log file and flushes it
    at least every ``flush_interval_s``. Use as a context manager or call
    :meth:`stop`. Made by :func:`open_recorder`."""

    def __init__(self, path: str | Path, flush_interval_s: float = 0.1) -> None:
        self.path = Path(path)
        self.frames = 0
        self._writer: MessageWriter = can.Logger(self.path)
        self._lock = threading.Lock()
        self._dirty = False
        self._last_flush = time.monotonic()
        self._interval = flush_interval_s
        self._stopped = threading.Event()
        self._notifier: can.Notifier | None = None
        self._owned_buses: list[can.BusABC] = []
        self._flusher = threading.Thread(target=self._flush_loop, name="bus-recorder", daemon=True)
        self._flusher.start()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if self._stopped.is_set():
                return
            self._writer.on_message_received(msg)
            self.frames += 1
            self._dirty = True
            if time.monotonic() - self._last_flush >= self._interval:
                self._flush_locked()

    def flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def stop(self) -> None:
        """Stop the notifier (if ours), write everything and close the file."""
        notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop()  # calls back into stop(): the notifier is already detached
        with self._lock:
            if self._stopped.is_set():
                return
            self._stopped.set()
            self._writer.stop()
        self._flusher.join(timeout=1.0)
        for bus in self._owned_buses:
            bus.shutdown()
        self._owned_buses.clear()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _flush_loop(self) -> None:
        while not self._stopped.wait(self._interval / 2):
            with self._lock:
                if self._dirty and not self._stopped.is_set():
                    self._flush_locked()

    def _flush_locked(self) -> None:
        writer = self._writer
        # BLFWriter buffers objects into compressed containers; _flush()
        # writes the pending container (python-can has no public hook).
        if isinstance(writer, can.BLFWriter):
            writer._flush()
        file = getattr(writer, "file", None)
        if file is not None and not file.closed:
            file.flush()
        self._dirty = False
        self._last_flush = time.monotonic()


def open_recorder(
    path: str | Path,
    bus: can.BusABC | Iterable[can.BusABC] | None = None,
    *,
    own_bus: bool = False,
    flush_interval_s: float = 0.1,
) -> Recorder:
    """Record to ``path`` (``.blf`` or ``.log``; format from the suffix).

    With ``bus`` (one or several), a :class:`can.Notifier` of the recorder's
    own feeds it; ``own_bus=True`` also shuts those buses down on
    :meth:`Recorder.stop`. Without ``bus``, add the recorder to an existing
    notifier: ``notifier.add_listener(recorder)``.
    """
    if flush_interval_s <= 0 or flush_interval_s > 0.1:
        raise ValueError(f"flush_interval_s must be in (0, 0.1] s, got {flush_interval_s}")
    recorder = Recorder(path, flush_interval_s)
    if bus is not None:
        buses = [bus] if isinstance(bus, can.BusABC) else list(bus)
        recorder._notifier = can.Notifier(buses, [recorder], timeout=0.05)
        if own_bus:
            recorder._owned_buses = buses
    return recorder


def replay(path: str | Path, bus: can.BusABC, *, realtime: bool = True) -> int:
    """Send every frame of a recording into ``bus`` (original spacing when
    ``realtime``); returns the number of frames sent."""
    sent = 0
    with can.LogReader(path) as reader:
        frames: Iterable[can.Message] = (
            can.MessageSync(reader, timestamps=True, skip=1.0) if realtime else reader
        )
        for msg in frames:
            if msg.is_error_frame:
                continue
            bus.send(msg)
            sent += 1
    return sent
