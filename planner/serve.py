"""Start ``streamlit run app.py`` on a free localhost port (browser test, benchmark), and
the Chromium settings they use (the Debian package ``chromium``, headless, no sandbox,
background networking off)."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
APP = REPO / "app.py"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: str | Path | None, port: int) -> subprocess.Popen:
    """``streamlit run app.py --server.headless true --server.port PORT
    --server.address 127.0.0.1``, with ``HUMPVIB_DATA_DIR=data_dir`` if given."""
    env = dict(os.environ)
    if data_dir is not None:
        env["HUMPVIB_DATA_DIR"] = str(data_dir)
    log = tempfile.TemporaryFile()  # not a pipe: an unread pipe can fill and block the server
    proc = subprocess.Popen(
        [sys.executable, "-m", "streamlit", "run", str(APP),
         "--server.headless", "true", "--server.port", str(port),
         "--server.address", "127.0.0.1", "--browser.gatherUsageStats", "false",
         "--server.fileWatcherType", "none"],
        cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    proc.log = log  # type: ignore[attr-defined]
    return proc


def wait_healthy(proc: subprocess.Popen, port: int, timeout_s: float = 60.0) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            err = server_log(proc)
            raise RuntimeError(f"streamlit exited ({proc.returncode}): {err[-2000:]}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/_stcore/health", timeout=1):
                return
        except OSError:
            time.sleep(0.2)
    raise TimeoutError(f"streamlit did not answer on port {port} within {timeout_s} s")


def stop_server(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    log = getattr(proc, "log", None)
    if log is not None:
        log.close()


def server_log(proc: subprocess.Popen) -> str:
    """What the server printed so far (the last 4000 characters)."""
    log = getattr(proc, "log", None)
    if log is None or log.closed:
        return ""
    log.seek(0)
    return log.read().decode(errors="replace")[-4000:]


def wait_log(proc: subprocess.Popen, text: str, timeout_s: float = 120.0) -> float:
    """Wait until the server has printed ``text``; return the seconds waited."""
    t0 = time.monotonic()
    while text not in server_log(proc):
        if proc.poll() is not None:
            raise RuntimeError(f"streamlit exited ({proc.returncode}): {server_log(proc)}")
        if time.monotonic() - t0 > timeout_s:
            raise TimeoutError(f"streamlit did not print {text!r} within {timeout_s} s: "
                               f"{server_log(proc)}")
        time.sleep(0.1)
    return time.monotonic() - t0


WARMED_UP = "ready in"  # what planner.cache.warm_up_logged prints when the default page is


@contextlib.contextmanager
def running_app(data_dir: str | Path | None = None, warmed_up: bool = False):
    """Yield the URL of a fresh app server; stop it afterwards. With ``warmed_up``, wait
    first until the server has computed its default page (``planner.cache.warm_up``)."""
    port = free_port()
    proc = start_server(data_dir, port)
    try:
        wait_healthy(proc, port)
        if warmed_up:
            wait_log(proc, WARMED_UP)
        yield f"http://127.0.0.1:{port}/"
    finally:
        stop_server(proc)
