"""CAN frames carried over Zenoh, as a python-can interface plugin.

Registered through the ``can.interface`` entry point (``zenoh =
"bus.zenoh_bus:ZenohBus"``), so any python-can program can do::

    bus = can.Bus(interface="zenoh", channel="twinrig",
                  listen=["tcp/127.0.0.1:7450"])           # one process
    bus = can.Bus(interface="zenoh", channel="twinrig",
                  connect=["tcp/127.0.0.1:7450"])          # the others

Semantics follow a real CAN bus and python-can's ``virtual`` interface: every
bus on the same channel sees every frame sent by the others, in the order
each sender sent them, without loss (reliable transport, blocking congestion
control); a bus does not receive its own frames unless
``receive_own_messages=True``. Arbitration is not emulated: frames of
different senders interleave in arrival order.

Keys
----
Channel = key-expression prefix. Each frame is published on
``<channel>/<id>``, the id in upper-case hex, 3 digits for 11-bit ids and 8
for 29-bit ids (``twinrig/020``, ``twinrig/18FF0001``). One key per id
rather than one per channel lets any Zenoh tool or bridge pick single
messages (``z_sub -k twinrig/030``) or the whole bus (``twinrig/*``) without
decoding the payload, at the cost of one cached publisher per id sent. A bus
subscribes to ``<channel>/*`` with remote origin only (that is how its own
frames are excluded) and filters in software through python-can's
``can_filters`` (the base class does it; this backend only overrides
``_recv_internal`` and ``send``). A liveliness token
``<channel>/_bus/<zenoh id>`` marks each bus, for :meth:`ZenohBus.wait_for_peers`.

Wire format: :mod:`bus.zenoh_wire` (a 15-byte header, then the data).
Received ``Message.timestamp`` is the arrival time at this bus, as with a
hardware interface (``preserve_timestamps=True`` keeps the sender's time).

Batches
-------
Each Python ``put`` costs tens of microseconds, and each received sample a
callback and a wake-up of the reader. A node that sends a burst of frames
and then waits for the answer (lockstep: the controller's tick and two
commands, the emulator's four ADC frames) sends the burst as one Zenoh
message, when it calls ``recv``. What python-can programs expect still
holds: every frame is delivered, in send order, without an explicit flush.

* ``send`` validates the frame and queues it; the first frame of a burst
  arms a linger timer (``LINGER_S``, a Linux ``timerfd``: no thread wakes
  while the timer is armed).
* ``recv`` (any thread) publishes the queue first and disarms the timer;
  so do :meth:`ZenohBus.flush`, :meth:`ZenohBus.send_many`, ``shutdown``,
  interpreter exit, and a queue of ``MAX_BATCH`` frames.
* A burst that no ``recv`` follows within the linger is published by the
  bus's flusher thread when the timer expires, and from then on the bus sends
  frame by frame (one put each, at once: the realtime pattern, where a node
  sends and then sleeps on its own clock, gets no added latency). It goes
  back to batching after ``BATCH_AGAIN_AFTER`` sends in a row that a
  ``recv`` followed within the linger.

One frame goes out alone, on its id's key; two or more go on
``<channel>/_batch`` as one payload (:func:`bus.zenoh_wire.pack_batch`).
Receivers unpack a batch into its frames in order (a malformed batch is
dropped whole and counted once in ``rx_malformed``). Tools that follow single
keys see batched frames only under ``<channel>/_batch``; ``<channel>/*``
sees everything. ``batch=False`` (and platforms without ``timerfd``) send
every frame at once, on its own key.

Zenoh settings
--------------
Peer mode by default, multicast scouting always off, endpoints on
127.0.0.1 only unless given. With neither ``listen`` nor ``connect`` the bus
uses a loopback rendezvous: it tries to listen on ``tcp/127.0.0.1:7450``
(the first bus on the machine gets it; for the others the failure is
ignored), listens on an ephemeral loopback port as well, and connects to
``tcp/127.0.0.1:7450``; Zenoh's gossip (over those links, not multicast)
completes the mesh. ``mode="client"`` connects to a router (``twinrig
router``, :func:`open_router`, or ``zenohd``; default
``tcp/127.0.0.1:7447``) for multi-host set-ups.

Shutdown undeclares the subscriber, token and publishers before closing the
session (the binding can hang on close with live subscribers), and runs in a
helper thread joined with a timeout, so :meth:`ZenohBus.shutdown` never hangs.
The subscriber callback runs on Zenoh's network thread (``indirect=False``),
so a program that forgets ``shutdown()`` still exits (a Python-thread
callback would keep the interpreter alive at exit).
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import ctypes.util
import json
import logging
import os
import queue
import threading
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import can
import zenoh
from can.typechecking import AutoDetectedConfig, CanFilters

from bus.zenoh_wire import (
    frame_key,
    pack_batch,
    pack_frame,
    unpack_batch,
    unpack_frame,
)

log = logging.getLogger(__name__)

DEFAULT_CHANNEL: Final = "twinrig"
#: Loopback rendezvous endpoint used when neither listen nor connect is given.
RENDEZVOUS_ENDPOINT: Final = "tcp/127.0.0.1:7450"
#: Ephemeral loopback listener (never all interfaces, unlike Zenoh's default).
EPHEMERAL_ENDPOINT: Final = "tcp/127.0.0.1:0"
#: Where a zenohd router listens by default.
ROUTER_ENDPOINT: Final = "tcp/127.0.0.1:7447"

#: Frames queued before ``send`` itself flushes (a period sends fewer).
MAX_BATCH: Final = 32
#: A burst not followed by a ``recv`` within this goes out anyway (then frame by frame).
LINGER_S: Final = 0.0005
#: First wait before retrying a connect endpoint that refused (doubling up to 1 s).
CONNECT_RETRY_S: Final = 0.05
#: Sends in a row followed by a ``recv`` within ``LINGER_S`` that turn batching back on.
BATCH_AGAIN_AFTER: Final = 8
#: Seconds :meth:`ZenohBus.shutdown` waits for Zenoh's session to close (the
#: default of ``close_timeout``); past it the session is abandoned, with a warning.
#: A close takes a few ms (7 ms at most in 20 on loopback); on a link that went
#: silent it waits for the transmit queue to drain over TCP, which never
#: comes: a process told to stop (SIGTERM) would hang there for minutes.
CLOSE_TIMEOUT_S: Final = 0.25
#: Seconds shutdown waits for the batch flusher thread before that.
FLUSHER_JOIN_S: Final = 1.0
#: Longest a ``put`` blocks on a full transmit queue (blocking congestion
#: control) before Zenoh closes that link (its default: 5 s). A link that
#: went silent (cable out, ``ip link set down``) fills the queue; the sender's
#: thread, the main thread of a realtime loop, would sit in ``put`` and never
#: see its stop flag, SIGTERM included. Past this bound the link closes, the
#: put returns, and the bus reconnects when the peer is back.
BLOCK_CLOSE_S: Final = 0.2
_BUS_TOKEN = "_bus"
_PROBE_KEY = "_probe"
_BATCH_KEY = "_batch"


class _Closed:
    """Sentinel put on the receive queue by shutdown to wake a blocked reader."""


_CLOSED: Final = _Closed()


class _LingerTimer:
    """A one-shot CLOCK_MONOTONIC ``timerfd`` (ctypes; Linux): ``arm`` and
    ``disarm`` are one syscall each, ``wait`` blocks without the GIL."""

    _CLOCK_MONOTONIC = 1
    _TFD_CLOEXEC = 0o2000000

    class _Itimerspec(ctypes.Structure):
        _fields_ = [("it_interval", ctypes.c_long * 2), ("it_value", ctypes.c_long * 2)]

    def __init__(self, linger_s: float) -> None:
        # PyDLL: the calls are short syscalls, no need to release the GIL
        libc = ctypes.PyDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        settime = libc.timerfd_settime
        settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
        settime.restype = ctypes.c_int
        self._settime = settime
        self.fd = int(libc.timerfd_create(self._CLOCK_MONOTONIC, self._TFD_CLOEXEC))
        if self.fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create")
        ns = max(1, round(linger_s * 1e9))
        self._arm = self._Itimerspec()
        self._arm.it_value[0], self._arm.it_value[1] = ns // 1_000_000_000, ns % 1_000_000_000
        self._now = self._Itimerspec()
        self._now.it_value[1] = 1
        self._off = self._Itimerspec()
        self._p_arm, self._p_now, self._p_off = (
            ctypes.addressof(x) for x in (self._arm, self._now, self._off))

    def arm(self) -> None:
        self._settime(self.fd, 0, self._p_arm, None)

    def disarm(self) -> None:
        self._settime(self.fd, 0, self._p_off, None)

    def fire_now(self) -> None:
        self._settime(self.fd, 0, self._p_now, None)

    def wait(self) -> None:
        with contextlib.suppress(BlockingIOError, InterruptedError):
            os.read(self.fd, 8)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


def _linger_timer() -> _LingerTimer | None:
    try:
        return _LingerTimer(LINGER_S)
    except (OSError, AttributeError):  # no timerfd (not Linux): frame by frame
        return None


#: Buses with a send queue, flushed at interpreter exit (a program that never
#: shuts its bus down still sends what it queued).
_LIVE: weakref.WeakSet[ZenohBus] = weakref.WeakSet()


@atexit.register
def _flush_at_exit() -> None:
    for bus in list(_LIVE):
        bus._flush_quietly()


@dataclass(frozen=True)
class ZenohBusStats:
    sent: int = 0
    received: int = 0
    rx_malformed: int = 0
    rx_overruns: int = 0
    tx_puts: int = 0
    """Zenoh messages published (a batch is one)."""
    tx_batches: int = 0
    """Of those, batches of two or more frames."""
    tx_linger_flushes: int = 0
    """Bursts the linger timer sent (no ``recv`` followed them)."""


def _endpoints(value: str | Sequence[str] | None) -> list[str] | None:
    if value is None:
        return None
    items = value.split(",") if isinstance(value, str) else list(value)
    out = [e.strip() for e in items if e and e.strip()]
    for e in out:
        if "/" not in e:
            raise ValueError(f"zenoh endpoint {e!r} must look like tcp/127.0.0.1:7450")
    return out


def _one_line(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    # zenoh appends " at /path/to/source.rs:NN." to its messages
    cut = text.find(" at /")
    return text[:cut].rstrip(". ") if cut > 0 else text


def read_credentials(path: str) -> tuple[str, str]:
    """``user:password`` (the first line of the file at ``path``): how a bus
    authenticates to a router started with a dictionary (``twinrig router
    --auth``); ``ValueError`` with one line otherwise."""
    try:
        line = next((ln.strip() for ln in Path(path).read_text().splitlines() if ln.strip()),
                    "")
    except OSError as exc:
        raise ValueError(f"zenoh credentials {path!r}: {exc.strerror}") from None
    user, colon, password = line.partition(":")
    if not colon or not user or not password:
        raise ValueError(f"zenoh credentials {path!r}: the first line must be user:password")
    return user, password


def _readable(what: str, path: str) -> str:
    """``path`` if it is a readable file; ``ValueError`` with one line otherwise."""
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise ValueError(f"{what} {path!r}: {exc.strerror}") from None
    return path


def _zenoh_config(mode: str, listen: list[str], connect: list[str],
                  strict_listen: bool, credentials: tuple[str, str] | None = None,
                  dictionary: str | None = None, tls: dict[str, str | bool] | None = None
                  ) -> zenoh.Config:
    """The session's settings: multicast scouting always off, the given endpoints;
    Zenoh's user/password authentication with ``credentials`` (this session's)
    or ``dictionary`` (a router's file of the ``user:password`` it accepts);
    ``tls``: keys of Zenoh's ``transport/link/tls`` (``root_ca_certificate``,
    ``listen_certificate``, ``listen_private_key``, ``enable_mtls``,
    ``connect_certificate``, ``connect_private_key``), for ``tls/`` endpoints."""
    config = zenoh.Config()
    for key, value in (tls or {}).items():
        config.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    if credentials is not None:
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(credentials[0]))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(credentials[1]))
    if dictionary is not None:
        config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(dictionary))
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(listen))
    config.insert_json5("connect/endpoints", json.dumps(connect))
    # a bus that starts before its peer listens connects within CONNECT_RETRY_S of the
    # listener appearing (Zenoh's default first retry is 1 s, backing off to 4 s)
    config.insert_json5("connect/retry", json.dumps({
        "period_init_ms": round(CONNECT_RETRY_S * 1e3), "period_max_ms": 1000,
        "period_increase_factor": 2}))
    config.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                        str(round(BLOCK_CLOSE_S * 1e6)))  # microseconds
    if not strict_listen:
        config.insert_json5("listen/exit_on_failure", "false")
    return config


def open_router(listen: Sequence[str] = (ROUTER_ENDPOINT,),
                auth: str | None = None, tls_cert: str | None = None,
                tls_key: str | None = None, tls_client_ca: str | None = None
                ) -> zenoh.Session:
    """A Zenoh router (the binding's ``router`` mode: what ``zenohd`` runs),
    listening on ``listen`` only, multicast scouting off: buses in
    ``mode="client"`` (or peers) connect to it and it routes their frames,
    for processes on hosts apart. ``auth``: a file of ``user:password`` lines,
    the only sessions it accepts (Zenoh's usrpwd authentication).
    ``tls_cert`` / ``tls_key``: its certificate (PEM, signed by the CA its
    clients give as ``tls_ca``) and private key, for ``tls/`` endpoints: the
    links are encrypted, and a client that does not trust the certificate
    does not connect. ``tls_client_ca``: mutual TLS, only clients with a
    certificate signed by that CA (their ``tls_cert`` / ``tls_key``) connect.
    ``can.CanInitializationError`` with one line when it cannot listen (port
    taken, address not on this host) or read a file."""
    endpoints = _endpoints(list(listen)) or [ROUTER_ENDPOINT]
    wants_tls = any(e.startswith("tls/") for e in endpoints)
    if wants_tls and (tls_cert is None or tls_key is None):
        raise can.CanInitializationError(
            f"router: a tls/ endpoint needs --tls-cert and --tls-key (listen={endpoints})")
    if not wants_tls and (tls_cert is not None or tls_key is not None or
                          tls_client_ca is not None):
        raise can.CanInitializationError(
            f"router: --tls-cert, --tls-key and --tls-client-ca need a tls/ endpoint "
            f"(listen={endpoints}); e.g. --listen tls/127.0.0.1:7447")
    tls: dict[str, str | bool] | None = None
    if tls_cert is not None and tls_key is not None:
        try:
            tls = {"listen_certificate": _readable("router --tls-cert", tls_cert),
                   "listen_private_key": _readable("router --tls-key", tls_key)}
            if tls_client_ca is not None:
                tls |= {"root_ca_certificate": _readable("router --tls-client-ca",
                                                         tls_client_ca),
                        "enable_mtls": True}
        except ValueError as exc:
            raise can.CanInitializationError(str(exc)) from None
    if auth is not None:
        try:
            lines = [ln for ln in Path(auth).read_text().splitlines() if ln.strip()]
        except OSError as exc:
            raise can.CanInitializationError(f"router --auth {auth!r}: {exc.strerror}") from None
        if not lines or any(":" not in ln for ln in lines):
            raise can.CanInitializationError(
                f"router --auth {auth!r}: one user:password per line")
    config = _zenoh_config("router", endpoints, [], strict_listen=True, dictionary=auth,
                           tls=tls)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise can.CanInitializationError(
            f"zenoh router (listen={endpoints}): {_one_line(exc)}") from exc


class ZenohBus(can.BusABC):
    """A CAN bus whose frames travel over Zenoh (see the module docstring).

    :param channel: key-expression prefix shared by the buses of one CAN
        network (no wildcards), default ``"twinrig"``.
    :param can_filters: python-can filters, applied by the base class.
    :param receive_own_messages: also receive the frames this bus sends.
    :param listen: Zenoh endpoints to listen on (list or comma-separated).
    :param connect: Zenoh endpoints to connect to (list or comma-separated).
    :param mode: ``"peer"`` (default) or ``"client"`` (needs a router).
    :param rx_queue_size: receive queue bound; 0 = unbounded. When full the
        oldest frame is dropped and counted in :attr:`stats`.
    :param preserve_timestamps: keep the sender's timestamps.
    :param close_timeout: seconds :meth:`shutdown` waits for Zenoh to close;
        :meth:`shutdown` returns within ``close_timeout + FLUSHER_JOIN_S``.
    :param batch: queue frames and send them as batches (module docstring);
        ``False``: one put per frame, at once.
    :param auth: a file whose first line is ``user:password``: authenticate
        to a router that asks for it (``twinrig router --auth``).
    :param tls_ca: the certificate (PEM) of the CA that signed the router's
        (``twinrig router --tls-cert``), for ``tls/`` endpoints: the bus
        connects only to a router whose certificate it signed, for the
        endpoint's address (the certificate's subjectAltName).
    :param tls_cert: this bus's own certificate (PEM) and ``tls_key`` its
        key, for a router with mutual TLS (``twinrig router --tls-client-ca``).
    """

    def __init__(
        self,
        channel: str = DEFAULT_CHANNEL,
        can_filters: CanFilters | None = None,
        receive_own_messages: bool = False,
        listen: str | Sequence[str] | None = None,
        connect: str | Sequence[str] | None = None,
        mode: str = "peer",
        rx_queue_size: int = 0,
        preserve_timestamps: bool = False,
        close_timeout: float = CLOSE_TIMEOUT_S,
        batch: bool = True,
        auth: str | None = None,
        tls_ca: str | None = None,
        tls_cert: str | None = None,
        tls_key: str | None = None,
        **kwargs: object,
    ) -> None:
        channel = str(channel or DEFAULT_CHANNEL).strip("/")
        if not channel or any(c in channel for c in "*$?#"):
            raise ValueError(
                f"zenoh channel {channel!r} must be a key expression without wildcards"
            )
        if mode not in ("peer", "client"):
            raise ValueError(f"zenoh mode must be 'peer' or 'client', got {mode!r}")
        listen_eps = _endpoints(listen)
        connect_eps = _endpoints(connect)
        strict_listen = True
        if mode == "client":
            if listen_eps:
                raise ValueError("a zenoh client does not listen; give connect= only")
            listen_eps = []
            connect_eps = connect_eps or [ROUTER_ENDPOINT]
        elif listen_eps is None and connect_eps is None:
            listen_eps = [RENDEZVOUS_ENDPOINT, EPHEMERAL_ENDPOINT]
            connect_eps = [RENDEZVOUS_ENDPOINT]
            strict_listen = False
        elif listen_eps is None:
            listen_eps = [EPHEMERAL_ENDPOINT]
        connect_eps = connect_eps or []

        self.channel_name = channel
        self.receive_own_messages = bool(receive_own_messages)
        self.preserve_timestamps = bool(preserve_timestamps)
        self._close_timeout = float(close_timeout)
        self._rx: queue.Queue[can.Message | _Closed] = queue.Queue(int(rx_queue_size))
        self._lock = threading.Lock()
        self._counts = {"sent": 0, "received": 0, "rx_malformed": 0, "rx_overruns": 0,
                        "tx_puts": 0, "tx_batches": 0, "tx_linger_flushes": 0}
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._closing = False
        # (key, payload) in send order; _tx_lock also orders the puts of
        # concurrent flushers
        self._tx: list[tuple[str, bytes]] = []
        self._tx_lock = threading.Lock()
        self._timer = _linger_timer() if batch else None
        self._batching = self._timer is not None  # now: queue bursts (else frame by frame)
        self._streak = 0  # frame by frame: sends in a row a recv soon followed
        self._last_send = 0.0
        self._sent_since_recv = False
        self._flusher: threading.Thread | None = None
        self.channel_info = (
            f"Zenoh CAN channel '{channel}' ({mode}, listen={listen_eps}, connect={connect_eps})"
        )

        try:
            credentials = read_credentials(auth) if auth is not None else None
            tls: dict[str, str | bool] | None = None if tls_ca is None else {
                "root_ca_certificate": _readable("zenoh tls_ca", str(tls_ca))}
            if (tls_cert is None) != (tls_key is None) or (tls_cert and tls is None):
                raise ValueError("zenoh tls_cert and tls_key go together, with tls_ca")
            if tls is not None and tls_cert is not None and tls_key is not None:
                tls |= {"connect_certificate": _readable("zenoh tls_cert", str(tls_cert)),
                        "connect_private_key": _readable("zenoh tls_key", str(tls_key)),
                        "enable_mtls": True}
        except ValueError as exc:
            raise can.CanInitializationError(str(exc)) from None
        config = _zenoh_config(mode, listen_eps, connect_eps, strict_listen, credentials,
                               tls=tls)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            hint = " (refused: the router's --auth has another user:password?)" \
                if credentials is not None else ""
            if any(e.startswith("tls/") for e in connect_eps):
                hint += (" (a tls/ router: is it running, and is its certificate signed by "
                         f"the CA of tls_ca={tls_ca!r}, for this address?)")
            raise can.CanInitializationError(
                f"zenoh bus '{channel}' ({mode}, listen={listen_eps}, connect={connect_eps}): "
                f"{_one_line(exc)}{hint}"
            ) from exc
        self._declare(channel)
        self._batch_key = f"{channel}/{_BATCH_KEY}"
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        if self._timer is not None:
            # daemon: a program that never shuts the bus down still exits (atexit flushes)
            self._flusher = threading.Thread(target=self._flush_loop, name="zenoh-bus-flush",
                                             daemon=True)
            self._flusher.start()
            _LIVE.add(self)

    def _declare(self, channel: str) -> None:
        """The subscriber, the probe publisher and the liveliness token."""
        try:
            # indirect=False: run the callback on Zenoh's own network thread.
            # With a plain Python callable the binding starts a non-daemon
            # Python thread per subscriber, and an interpreter whose bus was
            # never shut down then hangs at exit (threading joins it before
            # atexit could undeclare). _on_sample never blocks, which is what
            # running on the network thread requires.
            self._subscriber = self._session.declare_subscriber(
                f"{channel}/*",
                zenoh.handlers.Callback(self._on_sample, indirect=False),
                allowed_origin=zenoh.Locality.REMOTE,
            )
            self._probe = self._session.declare_publisher(
                f"{channel}/{_PROBE_KEY}", allowed_destination=zenoh.Locality.REMOTE
            )
            self._token_key = f"{channel}/{_BUS_TOKEN}/{self._session.zid()}"
            self._token = self._session.liveliness().declare_token(self._token_key)
        except zenoh.ZError as exc:
            self._session.close()  # type: ignore[no-untyped-call]
            raise can.CanInitializationError(f"zenoh bus '{channel}': {_one_line(exc)}") from exc

    # ------------------------------------------------------------------ python-can API

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise can.CanOperationError("the zenoh bus is shut down")
        if self._tx:  # what this node sent goes out before it waits for the answer
            self._flush_quietly()
        elif self._sent_since_recv:
            self._sent_since_recv = False
            if time.monotonic() - self._last_send < LINGER_S:
                self._streak += 1
                if self._streak >= BATCH_AGAIN_AFTER and self._timer is not None:
                    self._batching = True
            else:
                self._streak = 0
        try:
            item = self._rx.get(timeout=timeout)
        except queue.Empty:
            return None, False
        if isinstance(item, _Closed):
            self._enqueue(item)  # wake any other reader too
            raise can.CanOperationError("the zenoh bus is shut down")
        return item, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame: queued for the next batch (module docstring), or
        published at once with ``batch=False``. ``timeout`` is not used:
        Zenoh's blocking congestion control applies back-pressure instead of
        dropping."""
        key, payload = self._prepare(msg)
        if not self._batching:
            with self._tx_lock:  # after anything still queued from batching
                if self._tx:
                    self._flush_locked()
                self._put(key, payload)
            self._last_send = time.monotonic()
            self._sent_since_recv = True
        else:
            with self._tx_lock:
                tx = self._tx
                tx.append((key, payload))
                n = len(tx)
                if n == 1:
                    assert self._timer is not None
                    self._timer.arm()
            if n >= MAX_BATCH:
                self.flush()
        self._sent(payload)

    def send_many(self, msgs: Sequence[can.Message]) -> None:
        """Send ``msgs`` in order as one Zenoh message (after anything queued),
        on ``batch=False`` buses too: an explicit burst (bus.send.send_all)."""
        items = [self._prepare(m) for m in msgs]
        with self._tx_lock:
            self._tx.extend(items)
        self.flush()
        for _, payload in items:
            self._sent(payload)

    def flush(self) -> None:
        """Publish the queued frames now (one message); ``CanOperationError`` on failure."""
        with self._tx_lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        tx, self._tx = self._tx, []
        if tx and self._timer is not None:
            self._timer.disarm()
        while tx:
            chunk, tx = tx[:MAX_BATCH], tx[MAX_BATCH:]
            if len(chunk) == 1:
                self._put(*chunk[0])
            else:
                self._put(self._batch_key, pack_batch([p for _, p in chunk]))
                self._counts["tx_batches"] += 1  # under _tx_lock, like every flush

    def shutdown(self) -> None:
        """Undeclare everything, then close the session; idempotent, bounded in time."""
        if self._is_shutdown:
            return
        self._flush_quietly()
        super().shutdown()
        self._closing = True
        _LIVE.discard(self)
        if self._timer is not None and self._flusher is not None:
            self._timer.fire_now()  # the flusher sees _closing and ends
            self._flusher.join(FLUSHER_JOIN_S)
            if not self._flusher.is_alive():
                self._timer.close()
        self._enqueue(_CLOSED)
        closer = threading.Thread(target=self._close_zenoh, name="zenoh-bus-close", daemon=True)
        try:
            closer.start()
        except RuntimeError:  # interpreter finalising (shutdown from __del__)
            self._close_zenoh()
            return
        closer.join(self._close_timeout)
        if closer.is_alive():
            log.warning(
                "zenoh session of %s did not close within %.1f s; abandoned",
                self.channel_info,
                self._close_timeout,
            )

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        return [{"interface": "zenoh", "channel": DEFAULT_CHANNEL}]

    # ------------------------------------------------------------------ extras

    @property
    def stats(self) -> ZenohBusStats:
        with self._lock:
            return ZenohBusStats(**self._counts)

    @property
    def zid(self) -> str:
        return str(self._session.zid())

    def peers(self) -> list[str]:
        """Zenoh ids of the other buses on this channel that are reachable now."""
        replies = self._session.liveliness().get(f"{self.channel_name}/{_BUS_TOKEN}/*", timeout=0.5)
        found = []
        for reply in replies:
            if reply.ok is not None:
                key = str(reply.ok.key_expr)
                if key != self._token_key:
                    found.append(key.rsplit("/", 1)[-1])
        return found

    def wait_for_peers(self, count: int = 1, timeout: float = 5.0) -> bool:
        """Block until ``count`` other buses are on the channel and their
        subscriptions have reached this bus (frames sent afterwards arrive),
        or ``timeout`` passes. Zenoh, like CAN, has no history: frames sent
        before a receiver joins are not delivered to it."""
        deadline = time.monotonic() + timeout
        while True:
            if self._probe.matching_status and len(self.peers()) >= count:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    # ------------------------------------------------------------------ internals

    def _prepare(self, msg: can.Message) -> tuple[str, bytes]:
        if self._is_shutdown or self._closing:
            raise can.CanOperationError("the zenoh bus is shut down")
        limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
        if not 0 <= msg.arbitration_id <= limit:
            raise can.CanOperationError(f"arbitration id 0x{msg.arbitration_id:X} out of range")
        if len(msg.data) > (64 if msg.is_fd else 8):
            raise can.CanOperationError(f"{len(msg.data)} data bytes do not fit one frame")
        key = frame_key(self.channel_name, msg.arbitration_id, msg.is_extended_id)
        return key, pack_frame(msg, time.time())

    def _sent(self, payload: bytes) -> None:
        self._count("sent")
        if self.receive_own_messages:
            own = unpack_frame(payload, self.channel_name)
            own.is_rx = False
            self._enqueue(own)

    def _put(self, key: str, payload: bytes) -> None:
        """One Zenoh message; the caller holds ``_tx_lock``."""
        try:
            self._publisher(key).put(payload)
        except zenoh.ZError as exc:
            raise can.CanOperationError(f"zenoh put on {key}: {_one_line(exc)}") from exc
        self._counts["tx_puts"] += 1

    def _flush_quietly(self) -> None:
        """Flush where nobody can take an exception (recv, the flusher, exit)."""
        try:
            self.flush()
        except can.CanOperationError as exc:
            log.warning("zenoh bus %s: queued frames lost: %s", self.channel_info, exc)

    def _flush_loop(self) -> None:
        timer = self._timer
        assert timer is not None
        while True:
            timer.wait()  # the linger of a burst expired (or shutdown)
            if self._closing:
                return
            if self._tx:
                # a burst nobody received after: this program sends and goes
                # elsewhere (realtime): frame by frame from now on
                self._batching = False
                self._streak = 0
                self._count("tx_linger_flushes")
                self._flush_quietly()

    def _publisher(self, key: str) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            with self._lock:
                pub = self._publishers.get(key)
                if pub is None:
                    pub = self._session.declare_publisher(
                        key,
                        congestion_control=zenoh.CongestionControl.BLOCK,
                        reliability=zenoh.Reliability.RELIABLE,
                        express=True,  # no Zenoh-side batching: ours is per burst (above)
                    )
                    self._publishers[key] = pub
        return pub

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Zenoh thread: never block, never raise.
        if self._closing:
            return
        arrival = time.time()
        payload = sample.payload.to_bytes()
        try:
            if payload[:1] == b"\x02":
                msgs = unpack_batch(payload, self.channel_name)
            else:
                msgs = [unpack_frame(payload, self.channel_name)]
        except ValueError as exc:
            self._count("rx_malformed")
            log.debug("dropped malformed frame on %s: %s", sample.key_expr, exc)
            return
        with self._lock:
            self._counts["received"] += len(msgs)
        for msg in msgs:
            if not self.preserve_timestamps:
                msg.timestamp = arrival
            self._enqueue(msg)

    def _enqueue(self, msg: can.Message | _Closed) -> None:
        try:
            self._rx.put_nowait(msg)
        except queue.Full:
            # Overrun: drop the oldest frame, a control loop wants the newest.
            with contextlib.suppress(queue.Empty):
                self._rx.get_nowait()
            if not isinstance(msg, _Closed):
                self._count("rx_overruns")
            with contextlib.suppress(queue.Full):
                self._rx.put_nowait(msg)

    def _count(self, key: str) -> None:
        with self._lock:
            self._counts[key] += 1

    def _close_zenoh(self) -> None:
        try:
            for entity in (self._subscriber, self._token, self._probe):
                entity.undeclare()  # type: ignore[no-untyped-call]
            with self._lock:
                publishers, self._publishers = list(self._publishers.values()), {}
            for pub in publishers:
                pub.undeclare()  # type: ignore[no-untyped-call]
        except zenoh.ZError as exc:  # pragma: no cover - best effort
            log.warning("zenoh undeclare on %s: %s", self.channel_info, _one_line(exc))
        finally:
            self._session.close()  # type: ignore[no-untyped-call]
