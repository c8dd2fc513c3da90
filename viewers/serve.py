"""Serving the Rerun web viewer safely: loopback by default, ports checked before any work,
and the servers run by the ``rerun`` executable with an explicit ``--bind`` (rerun-sdk 0.41's
``serve_grpc`` / ``serve_web_viewer`` take no bind address and listen on every interface).

Importing this module does not import rerun.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ViewerError", "ServeConfig", "check_serve", "is_loopback", "free_port", "WebServer", "check_recording"]

DEFAULT_BIND = "127.0.0.1"


class ViewerError(RuntimeError):
    """The viewer cannot be served (busy port, bad bind address); the message names the fix."""


@dataclass(frozen=True)
class ServeConfig:
    """Where the web viewer listens."""

    bind: str = DEFAULT_BIND
    """Address the web viewer and its gRPC server bind to (0.0.0.0 / :: expose them)."""
    web_port: int = 9090
    """HTTP port of the web viewer ($TRACKAGENT_WEB_PORT)."""
    grpc_port: int = 9876
    """Port of the gRPC log server the viewer connects to ($TRACKAGENT_GRPC_PORT)."""

    @classmethod
    def from_env(cls, bind: str = DEFAULT_BIND) -> "ServeConfig":
        try:
            cfg = cls(bind, int(os.environ.get("TRACKAGENT_WEB_PORT", 9090)),
                      int(os.environ.get("TRACKAGENT_GRPC_PORT", 9876)))
        except ValueError:
            raise ViewerError("TRACKAGENT_WEB_PORT / TRACKAGENT_GRPC_PORT must be port numbers") from None
        for name, port in (("TRACKAGENT_WEB_PORT", cfg.web_port), ("TRACKAGENT_GRPC_PORT", cfg.grpc_port)):
            if not 1 <= port <= 65535:
                raise ViewerError(f"{name}={port}: a port number is 1-65535")
        return cfg

    @property
    def host(self) -> str:
        """The host to put into URLs (a wildcard bind is reached through loopback)."""
        if self.bind in ("0.0.0.0", "::", ""):
            return "127.0.0.1"
        return f"[{self.bind}]" if ":" in self.bind else self.bind

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{self.host}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.web_port}/?url={self.grpc_url}"


def is_loopback(addr: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if addr == "localhost":
        return True
    try:
        return ipaddress.ip_address(addr).is_loopback
    except ValueError:
        return False


def _family(addr: str) -> int:
    return socket.AF_INET6 if ":" in addr else socket.AF_INET


def _port_free(addr: str, port: int) -> bool:
    with socket.socket(_family(addr), socket.SOCK_STREAM) as s:
        try:
            s.bind((addr, port))
        except OSError:
            return False
    return True


def free_port(addr: str, start: int, avoid: tuple[int, ...] = ()) -> int | None:
    """The first port from ``start`` (up to 100 tried) that ``addr`` can bind."""
    for p in range(start, min(start + 100, 65536)):
        if p not in avoid and _port_free(addr, p):
            return p
    return None


def check_serve(cfg: ServeConfig) -> None:
    """Check the bind address and both ports before any work; ViewerError explains."""
    if cfg.web_port == cfg.grpc_port:
        raise ViewerError(f"TRACKAGENT_WEB_PORT and TRACKAGENT_GRPC_PORT are both {cfg.web_port}: the web viewer and "
                          "its data stream need two ports; set one of them to another")
    try:
        socket.getaddrinfo(cfg.bind, None)
        if not _port_free(cfg.bind, 0):
            raise OSError
    except OSError:
        raise ViewerError(f"--bind {cfg.bind}: not an address of this machine; use 127.0.0.1 (default) "
                          "or 0.0.0.0 to expose the viewer") from None
    for port, var, other in ((cfg.web_port, "TRACKAGENT_WEB_PORT", cfg.grpc_port),
                             (cfg.grpc_port, "TRACKAGENT_GRPC_PORT", cfg.web_port)):
        if not _port_free(cfg.bind, port):
            nxt = free_port(cfg.bind, port + 1, avoid=(other,))
            fix = f"{var}={nxt} (free now)" if nxt else f"{var}=<a free port>"
            raise ViewerError(f"port {port} on {cfg.bind} is in use (another viewer still running?): stop it, "
                              f"or run with {fix}")


def _rerun_exe() -> str:
    local = Path(sys.executable).parent / "rerun"
    exe = str(local) if local.is_file() else shutil.which("rerun")
    if not exe:
        raise ViewerError("the `rerun` executable is missing (pip install rerun-sdk); or use --save FILE.rrd")
    return exe


_WATCHDOG = """
import os, signal, subprocess, sys, threading
child = subprocess.Popen(sys.argv[1:], stdin=subprocess.DEVNULL)
def watch():
    sys.stdin.buffer.read()  # returns when the parent closes the pipe or dies, however it died
    os.killpg(0, signal.SIGTERM)
threading.Thread(target=watch, daemon=True).start()
sys.exit(child.wait())
"""
"""Runs the viewer as its child, in the process group it leads, and ends that whole group
when its stdin (a pipe from the trackagent process) reaches EOF: the viewer never outlives
its parent, also after SIGTERM or SIGKILL."""


class WebServer:
    """The web viewer and its gRPC log server, as a child ``rerun --serve-web`` process bound
    to ``cfg.bind``, under a watchdog that ends it with this process. ``recordings``: .rrd files
    it serves (else it waits for a recording stream to connect). ``stop()`` ends it."""

    def __init__(self, cfg: ServeConfig, memory_limit: str = "1GiB", timeout_s: float = 30.0,
                 recordings: tuple[str | Path, ...] = ()):
        check_serve(cfg)
        self.cfg = cfg
        cmd = [_rerun_exe(), "--serve-web", *map(str, recordings), "--bind", cfg.bind, "--port", str(cfg.grpc_port),
               "--web-viewer-port", str(cfg.web_port), "--server-memory-limit", memory_limit]
        self._log = tempfile.TemporaryFile()  # not a pipe: a long-serving viewer's log never fills it and blocks
        self.proc = subprocess.Popen([sys.executable, "-c", _WATCHDOG, *cmd], stdin=subprocess.PIPE,
                                     stdout=subprocess.DEVNULL, stderr=self._log, start_new_session=True)
        deadline = time.monotonic() + timeout_s
        connect = "127.0.0.1" if cfg.bind in ("0.0.0.0", "") else ("::1" if cfg.bind == "::" else cfg.bind)
        while not all(_listening(connect, p) for p in (cfg.grpc_port, cfg.web_port)):
            if self.proc.poll() is not None:
                raise ViewerError(f"the web viewer did not start: {self._last_log_line()}")
            if time.monotonic() > deadline:
                self.stop()
                raise ViewerError(f"the web viewer did not listen on {cfg.bind} within {timeout_s:g} s")
            time.sleep(0.1)

    def _last_log_line(self) -> str:
        import re

        self._log.seek(0)
        text = re.sub(r"\x1b\[[0-9;]*m", "", self._log.read().decode(errors="replace"))  # rerun colours its log
        lines = text.strip().splitlines()
        return lines[-1] if lines else f"exit {self.proc.returncode}"

    def wait(self, seconds: float | None = None) -> None:
        """Keep serving until ``seconds`` have passed (None: until Ctrl+C, which returns
        normally); ViewerError when the viewer process ends on its own meanwhile."""
        end = time.monotonic() + seconds if seconds is not None else None
        try:
            while end is None or time.monotonic() < end:
                if self.proc.poll() is not None:
                    raise ViewerError(f"the web viewer stopped: {self._last_log_line()}")
                time.sleep(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))
        except KeyboardInterrupt:
            pass

    def stop(self) -> None:
        """End the server: its whole process group (the ``rerun`` launcher script starts the
        viewer binary as a child)."""
        import signal

        def alive() -> bool:
            self.proc.poll()  # reap the launcher, else it lingers as a zombie of the group
            try:
                os.killpg(self.proc.pid, 0)
                return True
            except (ProcessLookupError, PermissionError):
                return False

        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()  # the watchdog's cue
        try:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                if not alive():
                    return
                os.killpg(self.proc.pid, sig)
                deadline = time.monotonic() + 5
                while alive() and time.monotonic() < deadline:
                    time.sleep(0.05)
        finally:
            self._log.close()


def _listening(addr: str, port: int) -> bool:
    with socket.socket(_family(addr), socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((addr, port)) == 0


def check_recording(path: str | Path) -> Path:
    """``path`` as a readable Rerun recording (its first chunk is read); ViewerError names the
    problem. (A missing file or another suffix is the caller's usage error.)"""
    import rerun as rr  # local: importing this module must not import rerun

    path = Path(path)
    try:
        next(iter(rr.chunk.RrdReader(str(path)).stream()), None)
    except Exception as exc:  # rerun raises RuntimeError / ValueError with the decoder's reason
        raise ViewerError(f"{path} is not a readable Rerun recording ({exc}); give an .rrd written by "
                          "--save") from None
    return path
