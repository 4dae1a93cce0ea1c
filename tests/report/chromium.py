"""Open a page in real headless Chromium and report what it rendered, over the DevTools
protocol on a pipe (``--remote-debugging-pipe``: NUL-terminated JSON on the child's fds 3
and 4), so no protocol library is needed.

:func:`render` loads a file, waits for its load event and returns every image's decoded
size, the console messages, log entries and uncaught exceptions, and optionally a
screenshot (PNG bytes).
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "chrome")


def find_chromium() -> str | None:
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class Rendered:
    images: list[dict]  # id, complete, naturalWidth, naturalHeight per <img>
    title: str
    errors: list[str] = field(default_factory=list)  # console errors, log errors, exceptions
    messages: list[str] = field(default_factory=list)  # every console / log message
    screenshot: bytes | None = None


class _Pipe:
    def __init__(self, exe: str, profile: str):
        self.to_r, self.to_w = os.pipe()  # we write, chromium reads (its fd 3)
        self.from_r, self.from_w = os.pipe()  # chromium writes (its fd 4), we read
        # one fresh profile per run; no sandbox (CI runs as root in a container)
        args = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                "--no-default-browser-check", "--disable-extensions", "--mute-audio",
                f"--user-data-dir={profile}", "--remote-debugging-pipe", "about:blank"]

        def fds() -> None:  # in the child: copies first, so a pipe already on 3 or 4 is kept
            a, b = os.dup(self.to_r), os.dup(self.from_w)
            os.dup2(a, 3)  # dup2 makes them inheritable
            os.dup2(b, 4)

        # the child's fds 3 and 4 are set in preexec_fn, so the parent's are not closed
        self.proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, preexec_fn=fds,
                                     close_fds=False)
        os.close(self.to_r)
        os.close(self.from_w)
        self.buf = b""
        self.next_id = 0
        self.events: list[dict] = []

    def send(self, method: str, params: dict | None = None, session: str | None = None
             ) -> int:
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.to_w, json.dumps(msg).encode() + b"\0")
        return self.next_id

    def read(self, deadline: float) -> dict:
        while b"\0" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("chromium did not answer in time")
            ready, _, _ = select.select([self.from_r], [], [], left)
            if ready:
                chunk = os.read(self.from_r, 1 << 20)
                if not chunk:
                    raise RuntimeError("chromium closed its DevTools pipe")
                self.buf += chunk
        raw, self.buf = self.buf.split(b"\0", 1)
        return json.loads(raw)

    def call(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 30.0) -> dict:
        want = self.send(method, params, session)
        deadline = time.monotonic() + timeout
        while True:
            msg = self.read(deadline)
            if msg.get("id") == want:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_event(self, method: str, timeout: float = 30.0) -> dict:
        for k, msg in enumerate(self.events):
            if msg.get("method") == method:
                return self.events.pop(k)
        deadline = time.monotonic() + timeout
        while True:
            msg = self.read(deadline)
            if msg.get("method") == method:
                return msg
            self.events.append(msg)

    def close(self) -> None:
        try:
            self.send("Browser.close")
        except OSError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self.to_w)
        os.close(self.from_r)


def render(path: str | Path, *, width: int = 1000, height: int = 1400,
           screenshot: bool = False, timeout: float = 60.0) -> Rendered:
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("no chromium on PATH")
    url = Path(path).resolve().as_uri()
    with tempfile.TemporaryDirectory(prefix="chua-chromium-") as profile:
        p = _Pipe(exe, profile)
        try:
            target = p.call("Target.createTarget", {"url": "about:blank"}, timeout=timeout)
            sess = p.call("Target.attachToTarget", {"targetId": target["targetId"],
                                                    "flatten": True})["sessionId"]
            for domain in ("Page", "Runtime", "Log"):
                p.call(f"{domain}.enable", session=sess)
            p.call("Emulation.setDeviceMetricsOverride", {"width": width, "height": height,
                                                          "deviceScaleFactor": 1,
                                                          "mobile": False}, session=sess)
            p.call("Page.navigate", {"url": url}, session=sess)
            p.wait_event("Page.loadEventFired", timeout)
            js = ("JSON.stringify({title: document.title, images: Array.from(document.images)"
                  ".map(i => ({id: i.id, complete: i.complete, naturalWidth: i.naturalWidth, "
                  "naturalHeight: i.naturalHeight}))})")
            res = p.call("Runtime.evaluate", {"expression": js, "returnByValue": True},
                         session=sess)
            info = json.loads(res["result"]["value"])
            shot = None
            if screenshot:
                shot = base64.b64decode(p.call("Page.captureScreenshot", {"format": "png"},
                                               session=sess)["data"])
            # drain what arrived meanwhile (console and log events come asynchronously)
            p.call("Runtime.evaluate", {"expression": "1"}, session=sess)
        finally:
            p.close()
    out = Rendered(info["images"], info["title"], screenshot=shot)
    for msg in p.events:
        m, prm = msg.get("method"), msg.get("params", {})
        if m == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in
                            prm.get("args", []))
            out.messages.append(f"console.{prm.get('type')}: {text}")
            if prm.get("type") in ("error", "assert"):
                out.errors.append(out.messages[-1])
        elif m == "Log.entryAdded":
            e = prm.get("entry", {})
            out.messages.append(f"log.{e.get('level')}: {e.get('text')} ({e.get('url', '')})")
            if e.get("level") == "error":
                out.errors.append(out.messages[-1])
        elif m == "Runtime.exceptionThrown":
            out.errors.append(f"exception: {prm.get('exceptionDetails', {}).get('text')}")
    return out
