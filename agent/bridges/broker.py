"""A throw-away mosquitto on 127.0.0.1 (``pwmp demo --scada``): Debian's binary, a
generated configuration, anonymous clients, nothing persisted.

Not for a plant: there, the broker is the site's (``deploy/mosquitto.conf``: TLS,
passwords, no anonymous clients).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

from pwmp.models.core.errors import PwmpError

#: where Debian's package puts the broker (not on a user's PATH)
SBIN = Path("/usr/sbin/mosquitto")


class BrokerError(PwmpError):
    """No mosquitto to run, or one that did not come up."""


def find_mosquitto() -> Path:
    """The mosquitto binary: on PATH, else Debian's ``/usr/sbin/mosquitto``.

    Raises
    ------
    BrokerError
        Neither exists (``apt-get install mosquitto``).
    """
    found = shutil.which("mosquitto")
    if found:
        return Path(found)
    if os.access(SBIN, os.X_OK):
        return SBIN
    raise BrokerError("mosquitto not found on PATH nor in /usr/sbin "
                      "(apt-get install mosquitto)")


def wait_listening(proc: subprocess.Popen, port: int, timeout: float,
                   host: str = "127.0.0.1") -> None:
    """Return once ``host:port`` accepts a connection; raise if ``proc`` exits first
    or ``timeout`` seconds pass (each try is one connect, retried every 20 ms)."""
    end = time.monotonic() + timeout
    while True:
        if proc.poll() is not None:
            err = proc.stderr.read().decode(errors="replace").strip() if proc.stderr else ""
            raise BrokerError(f"mosquitto exited ({proc.returncode}): "
                              f"{err.splitlines()[-1] if err else 'no message'}")
        try:
            socket.create_connection((host, port), timeout=1).close()
            return
        except OSError:
            if time.monotonic() > end:
                raise BrokerError(f"mosquitto did not listen on {host}:{port} within "
                                  f"{timeout:g} s") from None
            time.sleep(0.02)      # a retry period: a port has nothing to wait on


class LocalBroker:
    """mosquitto listening on ``127.0.0.1:port`` only, anonymous, not persisted; its
    configuration and log in ``folder``. A context manager: stopped on exit.

    Parameters
    ----------
    folder : Path
    port : int
    binary : Path, optional
        Default :func:`find_mosquitto`.
    timeout : float
        Seconds to wait for it to listen.
    """

    def __init__(self, folder: Path, port: int, binary: Path | None = None,
                 timeout: float = 10.0):
        self.folder, self.port, self.timeout = Path(folder), int(port), timeout
        if binary is not None and not (Path(binary).is_file()
                                       and os.access(binary, os.X_OK)):
            raise BrokerError(f"{binary}: no mosquitto binary there")
        self.binary = binary if binary is not None else find_mosquitto()
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> LocalBroker:
        import pwd

        self.folder.mkdir(parents=True, exist_ok=True)
        conf = self.folder / "mosquitto.conf"
        user = pwd.getpwuid(os.geteuid()).pw_name      # as root it would switch user
        conf.write_text(f"user {user}\npersistence false\nallow_anonymous true\n"
                        f"log_dest file {self.folder / 'mosquitto.log'}\n"
                        f"listener {self.port} 127.0.0.1\n")
        self.proc = subprocess.Popen([str(self.binary), "-c", str(conf)],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE)
        try:
            wait_listening(self.proc, self.port, self.timeout)
        except BrokerError:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=self.timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def __enter__(self) -> LocalBroker:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
