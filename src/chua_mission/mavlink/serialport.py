"""A serial port for MAVLink on POSIX, with the standard library only (termios, no pyserial).

A companion computer usually reaches its autopilot over a UART (Raspberry Pi ``/dev/ttyAMA0``,
a USB adapter ``/dev/ttyUSB0``, the autopilot's USB ``/dev/ttyACM0``). The port is opened
non-blocking, raw 8N1 without flow control at the given baud rate (termios ``B<baud>``), and
driven by the asyncio loop's reader and writer callbacks: bytes in go to ``on_data`` (the
link's stream framer), bytes out are written at once or queued until the port takes them.
Pseudo-terminals (``os.openpty``) behave the same, which is how the tests drive it.
"""

from __future__ import annotations

import asyncio
import os
import termios
from collections.abc import Callable


class SerialPort:
    """One open serial device. ``on_data(bytes)`` gets what arrives; ``on_closed()`` when the
    device goes away (unplugged)."""

    def __init__(self, device: str, baud: int, on_data: Callable[[bytes], None],
                 on_closed: Callable[[], None] | None = None) -> None:
        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            raise OSError(f"{device}: baud rate {baud} is not supported by this system")
        self.device, self.baud = device, baud
        self.on_data, self.on_closed = on_data, on_closed
        self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(self.fd)
            iflag, oflag, cflag, lflag = attrs[0], attrs[1], attrs[2], attrs[3]
            iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP
                       | termios.INLCR | termios.IGNCR | termios.ICRNL | termios.IXON
                       | termios.IXOFF | termios.IXANY)
            oflag &= ~termios.OPOST
            lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG
                       | termios.IEXTEN)
            cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB
                       | getattr(termios, "CRTSCTS", 0))
            cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
            attrs[0:4] = [iflag, oflag, cflag, lflag]
            attrs[4] = attrs[5] = speed
            attrs[6][termios.VMIN], attrs[6][termios.VTIME] = 0, 0
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except (termios.error, OSError):
            os.close(self.fd)
            raise
        self._out = bytearray()
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self.fd, self._readable)
        self.closed = False

    def _readable(self) -> None:
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:  # the device is gone (EIO on a closed pty, an unplugged adapter)
            self.close()
            if self.on_closed is not None:
                self.on_closed()
            return
        self.on_data(data)

    def write(self, data: bytes) -> None:
        if self.closed:
            return
        if self._out:
            self._out += data
            return
        try:
            n = os.write(self.fd, data)
        except BlockingIOError:
            n = 0
        if n < len(data):
            self._out += data[n:]
            self._loop.add_writer(self.fd, self._writable)

    def _writable(self) -> None:
        try:
            n = os.write(self.fd, self._out)
        except BlockingIOError:
            return
        except OSError:
            self.close()
            return
        del self._out[:n]
        if not self._out:
            self._loop.remove_writer(self.fd)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._loop.remove_reader(self.fd)
        self._loop.remove_writer(self.fd)
        os.close(self.fd)
