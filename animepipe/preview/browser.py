"""Open a preview page in a real headless Chromium and read what it shows.

Chromium (Debian's ``chromium``; ``ANIMEPIPE_CHROMIUM`` names another binary) is driven over
the DevTools protocol on a pipe (``--remote-debugging-pipe``: commands in on fd 3, replies out on
fd 4, each a JSON message ended by a NUL byte), so nothing listens on a port. WebGL runs on
SwiftShader (``--use-angle=swiftshader``), audio plays muted without a user gesture.

:func:`check_preview` loads a page from ``file://``, collects its console errors, uncaught
exceptions, failed loads and every request that is not ``data:``/``file:``/``blob:``, waits for
``window.animepipePreview.ready``, lets it play and reads the morph weights at given times.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from animepipe.errors import InputError

#: Chromium's switches for a headless run on a machine without a GPU, network or profile.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-dev-shm-usage",
    "--autoplay-policy=no-user-gesture-required",
    "--mute-audio",
    "--window-size=800,600",
)


def find_chromium() -> str | None:
    """The Chromium binary: ``$ANIMEPIPE_CHROMIUM``, else ``chromium`` (or its other names) on PATH."""
    env = os.environ.get("ANIMEPIPE_CHROMIUM")
    if env:
        return env if shutil.which(env) else None
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        found = shutil.which(name)
        if found:
            return found
    return None


class BrowserError(RuntimeError):
    """Chromium could not be started, or did not answer in time."""


class Chromium:
    """A headless Chromium on a DevTools pipe; use as a context manager.

    Parameters
    ----------
    executable : str, optional
        Default: :func:`find_chromium`.
    timeout_s : float
        How long one command may take to answer, s.
    """

    def __init__(self, *, executable: str | None = None, timeout_s: float = 60.0):
        self.executable = executable or find_chromium()
        if not self.executable:
            raise BrowserError("no Chromium found (apt-get install chromium, or set ANIMEPIPE_CHROMIUM)")
        self.timeout_s = float(timeout_s)
        self.events: queue.Queue = queue.Queue()
        self._replies: dict[int, dict] = {}
        self._cond = threading.Condition()
        self._next = 0
        self._proc: subprocess.Popen | None = None

    def __enter__(self) -> Chromium:
        self._profile = tempfile.mkdtemp(prefix="animepipe-chromium-")
        cmd_r, self._cmd_w = os.pipe()  # we write commands; Chromium reads them on fd 3
        self._out_r, out_w = os.pipe()  # Chromium writes replies on fd 4; we read them

        def fds() -> None:  # in the child: the pipe ends on fds 3 and 4 (inheritable)
            a = fcntl.fcntl(cmd_r, fcntl.F_DUPFD, 10)
            b = fcntl.fcntl(out_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        args = [self.executable, *CHROMIUM_FLAGS, f"--user-data-dir={self._profile}",
                "--remote-debugging-pipe", "about:blank"]  # fmt: skip
        self._proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            preexec_fn=fds,  # noqa: PLW1509 - needed to place the pipe on fds 3 and 4
            close_fds=False,
        )
        os.close(cmd_r)
        os.close(out_w)
        self._stderr: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._drain_stderr, daemon=True).start()
        return self

    def __exit__(self, *exc) -> None:
        with contextlib.suppress(Exception):
            self.send("Browser.close", timeout_s=5)
        if self._proc is not None:
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        with contextlib.suppress(OSError):
            os.close(self._cmd_w)
        shutil.rmtree(self._profile, ignore_errors=True)

    def _drain_stderr(self) -> None:
        for line in self._proc.stderr:
            self._stderr.append(line.decode("utf-8", "replace").rstrip())
            del self._stderr[:-50]

    def _read(self) -> None:
        buf = b""
        with os.fdopen(self._out_r, "rb", buffering=0) as fh:
            while True:
                chunk = fh.read(1 << 16)
                if not chunk:
                    break
                buf += chunk
                *msgs, buf = buf.split(b"\0")
                for raw in msgs:
                    msg = json.loads(raw)
                    if "id" in msg:
                        with self._cond:
                            self._replies[msg["id"]] = msg
                            self._cond.notify_all()
                    else:
                        self.events.put(msg)
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def send(self, method: str, params: dict | None = None, *, session: str | None = None,
             timeout_s: float | None = None) -> dict:  # fmt: skip
        """Send one DevTools command and wait for its result (events queue up in :attr:`events`)."""
        self._next += 1
        msg = {"id": self._next, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        with self._cond:
            while self._next not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or getattr(self, "_closed", False):
                    tail = "; ".join(self._stderr[-3:])
                    raise BrowserError(f"Chromium did not answer {method}" + (f" ({tail})" if tail else ""))
                self._cond.wait(left)
            reply = self._replies.pop(self._next)
        if "error" in reply:
            raise BrowserError(f"{method}: {reply['error'].get('message')}")
        return reply.get("result", {})

    def open_page(self) -> str:
        """Attach to the first page; returns the session id for page commands."""
        targets = self.send("Target.getTargets")["targetInfos"]
        page = next((t for t in targets if t["type"] == "page"), None)
        if page is None:
            page = {"targetId": self.send("Target.createTarget", {"url": "about:blank"})["targetId"]}
        attached = self.send("Target.attachToTarget", {"targetId": page["targetId"], "flatten": True})
        return attached["sessionId"]

    def evaluate(self, session: str, expression: str, *, timeout_s: float | None = None):
        """Evaluate JavaScript in the page (promises awaited) and return its JSON value."""
        r = self.send(
            "Runtime.evaluate",
            {"expression": expression, "awaitPromise": True, "returnByValue": True},
            session=session,
            timeout_s=timeout_s,
        )
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            text = (d.get("exception") or {}).get("description") or d.get("text")
            raise BrowserError(f"page script failed: {text}")
        return r["result"].get("value")

    def drain(self) -> list[dict]:
        out = []
        while True:
            try:
                out.append(self.events.get_nowait())
            except queue.Empty:
                return out


def _problems(events: list[dict]) -> tuple[list[str], list[str], list[str]]:
    """Console errors, console warnings and off-page requests among DevTools events."""
    errors, warnings, requests = [], [], []
    for e in events:
        m, p = e.get("method"), e.get("params", {})
        if m == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
            if p.get("type") in ("error", "assert"):
                errors.append(text)
            elif p.get("type") == "warning":
                warnings.append(text)
        elif m == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            errors.append((d.get("exception") or {}).get("description") or d.get("text", "exception"))
        elif m == "Log.entryAdded":
            entry = p.get("entry", {})
            if entry.get("level") == "error":
                errors.append(f"{entry.get('source')}: {entry.get('text')}")
            elif entry.get("level") == "warning":
                warnings.append(f"{entry.get('source')}: {entry.get('text')}")
        elif m == "Network.requestWillBeSent":
            url = p.get("request", {}).get("url", "")
            if url.split(":", 1)[0] not in ("data", "file", "blob", "about"):
                requests.append(url)
    return errors, warnings, requests


def check_preview(
    path: str | os.PathLike,
    *,
    times: list[float] | tuple[float, ...] = (),
    play_s: float = 1.0,
    screenshot: str | os.PathLike | None = None,
    executable: str | None = None,
    timeout_s: float = 90.0,
) -> dict:
    """Open a preview page from disk in headless Chromium, play it, and read its morph weights.

    Parameters
    ----------
    path : path-like
        The ``preview.html``.
    times : sequence of float
        Animation times (s) at which to read every morph weight (``weightsAt``).
    play_s : float
        How long to let it play (wall clock, s) before reading how far it got.
    screenshot : path-like, optional
        Write a PNG of the page after playing.
    executable : str, optional
        The Chromium binary (default: :func:`find_chromium`).
    timeout_s : float
        How long loading the page may take, s.

    Returns
    -------
    dict
        ``info`` (the page's ready value: names, duration, fps, frames, audioDuration, ...),
        ``console_errors``, ``console_warnings`` and ``requests`` (off-page URLs) as lists,
        ``played_s`` (animation time reached after playing ``play_s``), ``frames_drawn``,
        ``clock`` ("audio": the animation followed the audio's playback time; "wall": it could
        not play the audio),
        ``weights_moved`` (whether the weights shown after playing differ from those at 0),
        ``weights`` (one ``{name: weight}`` per time in ``times``), ``page_errors``, ``ok``
        (loaded, drew frames, played, no console or page error, no off-page request).

    Raises
    ------
    InputError
        The page does not exist.
    BrowserError
        Chromium is missing or does not answer.
    """
    page = Path(path).resolve()
    if not page.is_file():
        raise InputError(path, "no such preview page")
    with Chromium(executable=executable, timeout_s=timeout_s) as b:
        s = b.open_page()
        for domain in ("Runtime", "Log", "Network", "Page"):
            b.send(f"{domain}.enable", session=s)
        b.send("Page.navigate", {"url": page.as_uri()}, session=s)
        # wait for the page's own handle, then for it to be ready
        deadline = time.monotonic() + timeout_s
        loaded = "typeof window.animepipePreview === 'object' && document.readyState === 'complete'"
        while not b.evaluate(s, loaded):
            if time.monotonic() > deadline:
                raise BrowserError(f"{page}: the page did not load in {timeout_s:g} s")
            time.sleep(0.05)
        out: dict = {"info": None, "played_s": 0.0, "frames_drawn": 0, "clock": None, "weights": [],
                     "weights_moved": False}  # fmt: skip
        try:
            out["info"] = b.evaluate(s, "window.animepipePreview.ready", timeout_s=timeout_s)
        except BrowserError as exc:
            out["load_error"] = str(exc)
        if out["info"] is not None:
            w0 = b.evaluate(s, "window.animepipePreview.weights()")
            b.evaluate(s, "window.animepipePreview.play()")
            time.sleep(play_s)
            out["played_s"] = b.evaluate(s, "window.animepipePreview.time()")
            out["frames_drawn"] = b.evaluate(s, "window.animepipePreview.framesDrawn()")
            out["clock"] = b.evaluate(s, "window.animepipePreview.clock()")
            out["weights_moved"] = b.evaluate(s, "window.animepipePreview.weights()") != w0
            if screenshot is not None:
                import base64

                png = b.send("Page.captureScreenshot", {"format": "png"}, session=s)["data"]
                Path(screenshot).write_bytes(base64.b64decode(png))
            b.evaluate(s, "window.animepipePreview.pause()")
            out["weights"] = [
                b.evaluate(s, f"window.animepipePreview.weightsAt({float(t)!r})") for t in times
            ]
        out["page_errors"] = b.evaluate(s, "window.animepipePreview.errors")
        time.sleep(0.1)  # late console messages
        errors, warnings, requests = _problems(b.drain())
    out.update(console_errors=errors, console_warnings=warnings, requests=requests)
    out["ok"] = bool(
        out["info"] is not None
        and not errors
        and not requests
        and not out["page_errors"]
        and out["frames_drawn"] > 1
        and out["played_s"] > 0
    )
    return out
