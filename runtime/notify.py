"""The systemd service manager protocol (sd_notify): READY=1, WATCHDOG=1, STOPPING=1.

The protocol is one datagram per message to the AF_UNIX socket named in ``NOTIFY_SOCKET``
(a leading ``@`` = the abstract namespace), so the standard library covers it; the
``sdnotify`` package on PyPI does the same and has not changed since 2017.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


class Notifier:
    """Sends sd_notify messages to ``NOTIFY_SOCKET``; does nothing when it is not set (not
    started by systemd), so every service can call it unconditionally."""

    def __init__(self, environment: Mapping[str, str] | None = None) -> None:
        address = (os.environ if environment is None else environment).get("NOTIFY_SOCKET", "")
        self._address = "\0" + address[1:] if address.startswith("@") else address
        self._socket: socket.socket | None = None
        if self._address:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

    @property
    def is_enabled(self) -> bool:
        """True when systemd (or a test) listens on ``NOTIFY_SOCKET``."""
        return self._socket is not None

    def notify(self, message: str) -> bool:
        """Send ``message`` (e.g. "READY=1", "WATCHDOG=1"); False when not sent. A manager that
        went away must not stop the service, so a failed send is only reported."""
        if self._socket is None:
            return False
        try:
            self._socket.sendto(message.encode(), self._address)
        except OSError:
            return False
        return True

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._socket is not None:
            self._socket.close()
            self._socket = None
