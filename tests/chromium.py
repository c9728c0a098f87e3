"""Open a page in headless Chromium and say what it did: shared by the report tests (import it as ``chromium``).

The browser is driven over ``--remote-debugging-pipe`` (the DevTools protocol as NUL-separated JSON on
file descriptors 3 and 4: the standard library is enough, no websocket). It records every request the page
makes, every console message and exception, then reads the DOM and takes a screenshot. Without Chromium
the callers skip, saying so; with ``CI`` set they fail instead (ctools.in_ci). Every read has a deadline.
"""
from __future__ import annotations

import base64
import contextlib
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest

import ctools

SCREENSHOT = "report.png"
"""Where :func:`assert_renders` keeps the screenshot: beside the page (hil.results.html_report.SCREENSHOT)."""
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
PAGE_TIMEOUT_S = 45.0
"""The longest the browser may take from its start to a page loaded, read and captured."""
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1280,900", "--remote-debugging-pipe")
# What the page says about itself once loaded: tables and their rows, images and whether each decoded.
PROBE = """JSON.stringify({
  tables: [...document.querySelectorAll('table')].map(t => ({
    head: [...t.querySelectorAll('thead th')].map(h => h.textContent),
    rows: [...t.querySelectorAll('tbody tr')].map(r => [...r.children].map(c => c.textContent))})),
  images: [...document.images].map(i => ({complete: i.complete, width: i.naturalWidth, alt: i.alt})),
  title: document.title, scripts: document.scripts.length})"""


def require_chromium() -> None:
    if Path(CHROMIUM).exists():
        return
    if ctools.in_ci():
        pytest.fail("CI is set, so Chromium must be installed (apt-get install chromium)", pytrace=False)
    pytest.skip("chromium is not installed (apt-get install chromium): the report is not opened in a browser")


class Browser:
    """One headless Chromium over the DevTools pipe; every read is bounded by a deadline."""

    def __init__(self, deadline: float) -> None:
        self.deadline = deadline
        self.profile = tempfile.mkdtemp(prefix="pipebot-chromium-")
        ours_r, theirs_w = os.pipe()  # the browser writes on its fd 4
        theirs_r, ours_w = os.pipe()  # and reads on its fd 3

        def fds() -> None:  # in the child: dup to high numbers first, so that 3 and 4 cannot clobber each other
            a, b = os.dup(theirs_r), os.dup(theirs_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={self.profile}", "about:blank"],
                                     preexec_fn=fds, pass_fds=(3, 4), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL)
        os.close(theirs_r)
        os.close(theirs_w)
        self.rfd, self.wfd = ours_r, ours_w
        self.buf, self.n, self.events = b"", 0, []

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> Any:
        """Call ``method`` and return its result; events that arrive meanwhile are kept in ``events``."""
        self.n += 1
        msg = {"id": self.n, "method": method, "params": params or {}, **({"sessionId": session} if session else {})}
        os.write(self.wfd, json.dumps(msg).encode() + b"\0")
        while True:
            m = self.recv()
            if m.get("id") == self.n:
                assert "error" not in m, (method, m["error"])
                return m["result"]
            self.events.append(m)

    def recv(self) -> dict:
        while b"\0" not in self.buf:
            left = self.deadline - time.monotonic()
            if left <= 0 or not select.select([self.rfd], [], [], left)[0]:
                raise TimeoutError(f"Chromium said nothing within {PAGE_TIMEOUT_S:g} s")
            chunk = os.read(self.rfd, 1 << 20)
            if not chunk:
                raise EOFError(f"Chromium closed its pipe (exit {self.proc.poll()})")
            self.buf += chunk
        msg, _, self.buf = self.buf.partition(b"\0")
        return json.loads(msg)

    def wait_for(self, method: str) -> None:
        while not any(e.get("method") == method for e in self.events):
            self.events.append(self.recv())

    def close(self) -> None:
        with contextlib.suppress(OSError, EOFError, TimeoutError):
            os.write(self.wfd, json.dumps({"id": 0, "method": "Browser.close"}).encode() + b"\0")
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        os.close(self.rfd)
        os.close(self.wfd)
        shutil.rmtree(self.profile, ignore_errors=True)


def open_page(page: Path, screenshot: Path | None = None) -> dict[str, Any]:
    """Load ``page`` in Chromium: its DOM facts (:data:`PROBE`), the requests, the errors; and a screenshot."""
    require_chromium()
    b = Browser(time.monotonic() + PAGE_TIMEOUT_S)
    try:
        target = b.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        sid = b.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            b.send(f"{domain}.enable", session=sid)
        b.send("Page.navigate", {"url": page.resolve().as_uri()}, session=sid)
        b.wait_for("Page.loadEventFired")
        facts = json.loads(b.send("Runtime.evaluate", {"expression": PROBE, "returnByValue": True},
                                  session=sid)["result"]["value"])
        if screenshot is not None:
            shot = b.send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True}, session=sid)
            screenshot.write_bytes(base64.b64decode(shot["data"]))
        b.send("Runtime.evaluate", {"expression": "1"}, session=sid)  # the events of the page so far are in
    finally:
        b.close()
    ev = [e for e in b.events if e.get("sessionId") == sid]
    facts["requests"] = [e["params"]["request"]["url"] for e in ev if e.get("method") == "Network.requestWillBeSent"]
    facts["errors"] = (
        [" ".join(str(a.get("value", a.get("description", ""))) for a in e["params"]["args"])
         for e in ev if e.get("method") == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "assert")]
        + [e["params"]["exceptionDetails"].get("text", "") for e in ev if e.get("method") == "Runtime.exceptionThrown"]
        + [e["params"]["entry"]["text"] for e in ev
           if e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error"])
    return facts


def assert_renders(page: Path, images: int) -> dict[str, Any]:
    """The page opens with no error, fetches only itself, has tables, and ``images`` images, every one decoded."""
    facts = open_page(page, page.parent / SCREENSHOT)
    assert facts["errors"] == []
    # the figures are data: URIs: the page is the only thing loaded from anywhere
    assert [u for u in facts["requests"] if not u.startswith("data:image/png;base64,")] == [page.resolve().as_uri()]
    assert facts["scripts"] == 0
    assert facts["tables"] and all(t["rows"] for t in facts["tables"])
    assert len(facts["images"]) == images
    assert all(i["complete"] and i["width"] > 0 for i in facts["images"]), facts["images"]
    shot = (page.parent / SCREENSHOT).read_bytes()
    assert shot[:8] == b"\x89PNG\r\n\x1a\n" and len(shot) > 20_000
    return facts


def table(facts: dict[str, Any], first_head: str) -> dict[str, Any]:
    """The first table of :func:`open_page`'s facts whose first column is headed ``first_head``."""
    return next(t for t in facts["tables"] if t["head"] and t["head"][0] == first_head)
