"""The board's hardware interface (the ros2_control split): open / read / write over pyserial.

No Zenoh here. `BoardHardware` owns the serial port, the frame decoder and the
board's 16-bit sequence numbers; the service loop (services/board_io/main.py) owns policy (stale
duties, keep-alive, back-off, status). `softhand doctor` opens the board with it too.
"""

from __future__ import annotations

import os
import select
import threading
import time
from dataclasses import dataclass

import serial

from softhand import protocol as p

BOARD_KINDS = {p.BOARD_SIM: "sim-board", p.BOARD_FCB: "fcb", p.BOARD_FCB_SIMAVR: "fcb-simavr"}

# what a vanished port raises: pyserial wraps most errors in SerialException,
# a pty whose master closed gives OSError(EIO) or "returned no data"
LINK_ERRORS = (OSError, serial.SerialException, ValueError)


class LinkError(RuntimeError):
    """The board did not answer (no HELLO) or answered with something we refuse."""


def resolve_port(port: str, hand_id: str, endpoint: str) -> str:
    """`sim` -> the sim-board's pty link in the runtime dir; else a device path or pyserial URL."""
    if port == "sim":
        from softhand.config import sim_pty_link

        return str(sim_pty_link(hand_id, endpoint))
    return port


class SeqUnwrapper:
    """Board uint16 seq (one counter over all frame types) -> monotonic 64-bit seq.

    Counts gaps (lost frames). A jump backwards (board reset) or a repeat is
    counted as a reset, not as 65535 lost frames. `relink()` after a reconnect:
    the next frame continues at +1, so downstream seq stays strictly increasing.
    """

    def __init__(self):
        self.seq = -1
        self._last16: int | None = None
        self.gaps = 0
        self.resets = 0

    def relink(self) -> None:
        self._last16 = None

    def __call__(self, s16: int) -> int:
        last = self._last16
        self._last16 = s16
        if last is None:
            self.seq = s16 if self.seq < 0 else self.seq + 1
            return self.seq
        delta = (s16 - last) & 0xFFFF
        if delta == 0 or delta >= 0x8000:
            self.resets += 1
            self.seq += 1
        else:
            self.gaps += delta - 1
            self.seq += delta
        return self.seq


@dataclass
class BoardInfo:
    protocol_version: int = 0
    n_fingers: int = 0
    sensor_rate_hz: int = 0
    board_kind: str = ""
    firmware: str = ""


class BoardHardware:
    """One board on one serial port. `read()` from one thread; `write_duty()` from any."""

    def __init__(self, port: str, baud: int, n_fingers: int, sensor_hz: int, hello_timeout_s: float,
                 read_timeout_s: float = 0.01, write_timeout_s: float = 0.2,
                 expected_limits: p.BoardLimits | None = None):
        self.port = port
        self.baud = baud
        self.n_fingers = n_fingers
        self.sensor_hz = sensor_hz
        self.hello_timeout_s = hello_timeout_s
        self.expected_limits = expected_limits  # None: accept any (tests of the link alone)
        self.read_timeout_s = read_timeout_s
        self.write_timeout_s = write_timeout_s
        self.ser: serial.Serial | None = None
        self.decoder = p.FrameDecoder(n_fingers)
        self.info = BoardInfo()
        self._tx_seq = 0
        self._wlock = threading.Lock()
        self.write_error: str | None = None  # set by a failed write; the reader reconnects
        self.frames_written = 0

    # ------------------------------------------------------------ open/close
    def open(self) -> None:
        """Open the port (raises OSError/SerialException when it is not there)."""
        self.close()
        self.write_error = None
        if "://" in self.port:
            ser = serial.serial_for_url(self.port, baudrate=self.baud, timeout=self.read_timeout_s,
                                        write_timeout=self.write_timeout_s)
        else:
            # exclusive: a second board-io on the same port would feed the board's watchdog for us
            ser = serial.Serial(self.port, self.baud, timeout=self.read_timeout_s,
                                write_timeout=self.write_timeout_s, exclusive=True)
        try:
            ser.reset_input_buffer()
        except LINK_ERRORS:
            pass
        self.ser = ser

    def close(self) -> None:
        with self._wlock:
            ser, self.ser = self.ser, None
        if ser is not None:
            try:
                ser.close()
            except LINK_ERRORS:
                pass

    @property
    def is_open(self) -> bool:
        return self.ser is not None

    # ------------------------------------------------------------ handshake
    def handshake(self, stop=None, attempts: int = 2) -> list[tuple[int, p.Message]]:
        """0x00, HELLO_REQ, CONFIG; wait for HELLO (hello_timeout_s per attempt).

        Returns the frames that arrived with or after the HELLO (HELLO first).
        Raises LinkError (no HELLO, wrong version or finger count) or a LINK_ERROR.
        """
        for _ in range(attempts):
            self.write_raw(b"\x00" + p.encode_frame(p.HelloReq(), self._next_seq())
                           + p.encode_frame(p.Config(self.sensor_hz), self._next_seq()))
            deadline = time.monotonic() + self.hello_timeout_s
            while time.monotonic() < deadline:
                if stop is not None and stop:
                    raise LinkError("stopping")
                msgs = self.read()
                for j, (seq, msg) in enumerate(msgs):
                    if isinstance(msg, p.Hello):
                        self.accept_hello(msg)
                        return msgs[j:]
        raise LinkError(f"no HELLO from {self.port} within {attempts} x {self.hello_timeout_s:g} s")

    def accept_hello(self, h: p.Hello) -> None:
        if h.protocol_version != p.PROTOCOL_VERSION:
            raise LinkError(f"board speaks protocol v{h.protocol_version}, board-io speaks v{p.PROTOCOL_VERSION}")
        if h.n_fingers != self.n_fingers:
            raise LinkError(f"board has {h.n_fingers} fingers, the hand config {self.n_fingers}")
        if self.expected_limits is not None and h.limits != self.expected_limits:
            raise LinkError("board limits disagree with the hand config [limits] (rebuild the firmware with "
                            "deploy/firmware/src/limits.h or fix the config): "
                            + "; ".join(h.limits.differences(self.expected_limits)))
        self.info = BoardInfo(h.protocol_version, h.n_fingers, h.sensor_rate_hz,
                              BOARD_KINDS.get(h.board_kind, f"unknown-{h.board_kind}"), h.firmware)

    # ------------------------------------------------------------ I/O
    def read(self) -> list[tuple[int, p.Message]]:
        """Everything available now (blocks at most read_timeout_s for the first byte)."""
        ser = self.ser
        if ser is None:
            raise serial.SerialException("port is closed")
        if self.write_error:
            raise serial.SerialException(f"write failed: {self.write_error}")
        fd = getattr(ser, "fd", None)
        if isinstance(fd, int):
            # a POSIX port: one select + one read gets everything that is there (pyserial's
            # read(in_waiting or 1) would take two calls per frame: 1 byte, then the rest)
            r, _, _ = select.select((fd,), (), (), self.read_timeout_s)
            if not r:
                return []
            data = os.read(fd, 4096)
            if not data:  # readable but empty: the device went away (pyserial says the same)
                raise serial.SerialException("device reports readiness to read but returned no data")
        else:  # pyserial URL handlers (loop://, socket://, rfc2217://)
            data = ser.read(ser.in_waiting or 1)
            if not data:
                return []
        return self.decoder.feed(data)

    def _next_seq(self) -> int:
        s = self._tx_seq
        self._tx_seq = (s + 1) & 0xFFFF
        return s

    def write_raw(self, data: bytes) -> None:
        with self._wlock:
            ser = self.ser
            if ser is None:
                raise serial.SerialException("port is closed")
            ser.write(data)

    def write_clear(self, mask: int) -> bool:
        """One CLEAR frame: the board forgets the latched limit trips of the fingers in mask."""
        with self._wlock:
            ser = self.ser
            if ser is None:
                return False
            try:
                ser.write(p.encode_frame(p.Clear(mask), self._next_seq()))
            except LINK_ERRORS as e:
                self.write_error = str(e) or type(e).__name__
                return False
            return True

    def write_duty(self, duty_wire: tuple[int, ...]) -> bool:
        """One DUTY frame (0.01 % units). False (and write_error set) when the port is gone."""
        with self._wlock:
            ser = self.ser
            if ser is None:
                return False
            frame = p.encode_frame(p.Duty(duty_wire), self._next_seq())
            try:
                _write_now(ser, frame)
            except LINK_ERRORS as e:  # includes SerialTimeoutException
                self.write_error = str(e) or type(e).__name__
                return False
            self.frames_written += 1
            return True


def _write_now(ser, data: bytes) -> None:
    """One os.write on a POSIX port (pyserial opens it non-blocking); pyserial's write, with its
    write timeout, only for what a full buffer did not take, and for URL handlers.

    pyserial's own write follows every os.write with a select for writability and builds a
    Timeout: two more system calls per 12-byte DUTY frame on the hot path."""
    fd = getattr(ser, "fd", None)
    if isinstance(fd, int):
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            n = 0
        if n == len(data):
            return
        data = data[n:]
    ser.write(data)
