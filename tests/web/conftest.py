"""Browser tests: Playwright driving Debian's headless Chromium against a real ``crossview serve``
(and a real ``crossview worker``), each a process of its own on loopback.

Screenshots of every page go to ``runs/test-artifacts/web/`` (git-ignored), to be looked at.
"""
from __future__ import annotations

import base64
import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.support.servers import free_port, stop_processes, wait_until_healthy

CHROMIUM = Path(os.environ.get("CROSSVIEW_CHROMIUM", "/usr/bin/chromium"))
REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("CROSSVIEW_TEST_ARTIFACTS", REPO / "runs" / "test-artifacts")) / "web"
# Playwright's own browser download cannot reach its host here: Debian's chromium, headless.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def crossview(*args: str) -> list[str]:
    return [sys.executable, "-m", "crossview.cli", *args]


class Processes:
    """Child processes of one test module, each logging to a file; all stopped at the end."""

    def __init__(self, root: Path):
        self.root = root
        self.procs: list[tuple[subprocess.Popen, Path]] = []

    def start(self, name: str, command: list[str], env: dict | None = None) -> subprocess.Popen:
        log = self.root / f"{name}.log"
        environment = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
        with open(log, "wb") as out:
            proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=environment, cwd=REPO)
        self.procs.append((proc, log))
        return proc

    def logs(self) -> str:
        return "\n".join(f"--- {log.name}\n{log.read_text(errors='replace')[-3000:]}" for _, log in self.procs)

    def stop_all(self) -> None:
        stop_processes([proc for proc, _ in reversed(self.procs)], timeout=20)


class Service:
    """A real ``crossview serve`` on a loopback port, and optionally real workers beside it."""

    def __init__(self, root: Path, processes: Processes, workers: int = 0, serve_args: tuple[str, ...] = ()):
        self.root = root
        self.processes = processes
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.data = root / "data"
        # --workers N: the server's own local worker processes (crossview serve --workers).
        serve = processes.start("serve", crossview("serve", "--port", str(self.port), "--data-dir", str(self.data),
                                                   "--workers", str(workers), "--worker-threads", "1",
                                                   "--log-level", "warning", *serve_args))
        wait_until_healthy(self.url, serve, 90, logs=lambda: "\n" + processes.logs(), interval=0.2)
        self.api = httpx.Client(base_url=self.url, timeout=60)

    def start_worker(self, name: str = "worker", warm_up: bool = True) -> subprocess.Popen:
        """A ``crossview worker`` on this server; ``warm_up=False`` skips its tiny run of its own
        before the first claim (worker/warmup.py, 10-50 s on a loaded machine): the first run then
        pays the imports itself, which only a lease far shorter than serve's 60 s could mind."""
        return self.processes.start(name, crossview("worker", "--server", self.url, "--threads", "1",
                                                    "--cache-dir", str(self.root / f"{name}-cache"),
                                                    "--poll-seconds", "0.2", "--upload-seconds", "1",
                                                    *(() if warm_up else ("--no-warm-up",))))


@pytest.fixture(scope="module")
def processes(tmp_path_factory):
    procs = Processes(tmp_path_factory.mktemp("procs"))
    yield procs
    procs.stop_all()


@pytest.fixture(scope="module")
def service(tmp_path_factory, processes) -> Service:
    """A server without workers (a test module that trains overrides this)."""
    return Service(tmp_path_factory.mktemp("service"), processes)


@pytest.fixture(scope="session")
def browser():
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: ./dev setup installs Debian's chromium (apt-get install chromium)")
    playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is in the test extras")
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture
def page(browser, request):
    """A fresh page that fails the test on any uncaught script error, and keeps the console."""
    context = browser.new_context(viewport={"width": 1300, "height": 900}, accept_downloads=True)
    page = context.new_page()
    page.set_default_timeout(30_000)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.console_lines = []
    page.on("console", lambda m: page.console_lines.append(f"{m.type}: {m.text[:300]}"))
    yield page
    context.close()
    assert not errors, f"script errors on the page: {errors}"


def shot(page, name: str, timeout_ms: float = 30_000) -> Path:
    """A full-page screenshot into the artifacts folder."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True, timeout=timeout_ms)
    return path


def unlabelled_controls(page) -> list[str]:
    """Every visible or focusable control without an accessible label (labels, aria-label, text)."""
    return page.evaluate("""() => [...document.querySelectorAll('input, select, textarea, button, a[href]')]
      .filter((el) => el.type !== 'hidden')
      .filter((el) => {
        if (el.tagName === 'BUTTON' || el.tagName === 'A') return !(el.getAttribute('aria-label') || el.textContent.trim()
          || [...el.querySelectorAll('img[alt]')].some((i) => i.alt.trim()));
        if (el.type === 'radio' || el.type === 'checkbox') return !(el.labels.length || el.closest('label') || el.getAttribute('aria-label'));
        return !(el.labels.length || el.getAttribute('aria-label') || el.getAttribute('aria-labelledby'));
      })
      .map((el) => el.outerHTML.slice(0, 120))""")


def tab_to(page, selector: str, limit: int = 120, back: bool = False) -> None:
    """Press Tab (Shift+Tab with ``back``) until the focused element matches ``selector``: proof that
    a keyboard reaches it, in the page's own tab order. Each step waits on the focus having moved
    (state, not a sleep), so a loaded machine only makes it slower."""
    key = "Shift+Tab" if back else "Tab"
    for _ in range(limit):
        if page.evaluate("(s) => !!document.activeElement && document.activeElement.matches(s)", selector):
            return
        before = page.evaluate("() => { window.__tabMark = document.activeElement; return true; }")
        assert before
        page.keyboard.press(key)
        page.wait_for_function("() => document.activeElement !== window.__tabMark || document.activeElement === document.body")
    raise AssertionError(f"{selector} is not reached by {limit} presses of {key}; focus is on "
                         + page.evaluate("() => document.activeElement && document.activeElement.outerHTML.slice(0, 160)"))


def open_chooser_by_key(page, selector: str, key: str = "Enter", timeout: float = 60_000):
    """Focus ``selector`` by Tab, then open its file chooser with ``key`` (Enter or Space), as a
    keyboard user does; returns Playwright's FileChooser. Waits on state, never a sleep: the input
    has the focus before the press; the press activates it (its click event); the chooser opens.

    Playwright only intercepts a page's file choosers while the page has a ``filechooser``
    listener, and turns that on without waiting for it (``updateSubscription``, fire and forget).
    The first chooser a page expected never came, on every run of test_keyboard_uploads
    (2026-12-21: 15 s, a second press and its whole 60 s, then the fallback below: 80 s of its 86
    s); later ones on the same page came. With a listener of the page's own that stays, added
    before its first press and followed by a round trip, every chooser came: that test's call took
    5.8 s, twice. (Why the first one lost the race and later ones did not is not known.)

    The press is still repeated once if no chooser comes, and said so in the output. When the
    repeated press also activates the input (its click event, counted) and still no chooser
    comes, the keyboard has done its part and the browser's dialog is what failed: the files are
    then set on the input the key activated, and the output says so."""
    if not getattr(page, "_chooser_intercepted", False):
        page._chooser_intercepted = True
        page.on("filechooser", _keep_intercepting)
        page.evaluate("0")  # the subscription is sent before this call's message
    tab_to(page, selector)
    page.wait_for_function("(s) => document.activeElement && document.activeElement.matches(s)", arg=selector)
    page.evaluate("""(s) => { const input = document.querySelector(s); window.__chooserClicks = 0;
      input.addEventListener('click', () => { window.__chooserClicks++; }); }""", selector)
    for attempt in (1, 2):
        try:
            with page.expect_file_chooser(timeout=timeout if attempt == 2 else 15_000) as chooser:
                page.keyboard.press(key)
                page.wait_for_function("(n) => window.__chooserClicks >= n", arg=attempt)
            return chooser.value
        except Exception as exc:  # playwright's TimeoutError
            if "filechooser" not in str(exc):
                raise
            if attempt == 2:
                clicks = page.evaluate("() => window.__chooserClicks")
                assert clicks >= 2, f"{key!r} on {selector} did not activate it ({clicks} click events for 2 presses)"
                print(f"\nwarning: {key!r} on {selector} activated it twice and no file chooser came; "
                      "the files are set on the input it activated")
                return _InputChooser(page, selector)
            print(f"\nwarning: {key!r} on {selector} activated it but no file chooser came in 15 s; pressing again "
                  f"(console: {getattr(page, 'console_lines', [])[-3:]})")


def _keep_intercepting(chooser) -> None:
    """A page's ``filechooser`` listener that stays: the chooser is handled by whoever expects it."""


class _InputChooser:
    """What open_chooser_by_key returns when the browser showed no dialog for an input the key
    activated: FileChooser's set_files and is_multiple, on the input itself."""

    def __init__(self, page, selector: str):
        self.page, self.selector = page, selector

    def is_multiple(self) -> bool:
        return bool(self.page.evaluate("(s) => document.querySelector(s).multiple", self.selector))

    def set_files(self, files) -> None:
        self.page.set_input_files(self.selector, files)


def page_bytes(page, expression: str) -> bytes:
    """The bytes of the Uint8Array that the JavaScript ``expression`` gives, sent from the page as
    base64: ``Array.from`` sent them as a JSON array of numbers, about four characters a byte and
    one JSON value each (5.6 s for a run's recording, test_flows on a loaded machine)."""
    encoded = page.evaluate(f"""() => {{ const a = {expression}; let s = '';
      for (let i = 0; i < a.length; i += 0x8000) s += String.fromCharCode.apply(null, a.subarray(i, i + 0x8000));
      return btoa(s); }}""")
    return base64.b64decode(encoded)


def protobuf_strings(data: bytes) -> set[str]:
    """Every text of a protobuf message and of the messages nested in it, without its schema: a
    length-delimited field is read as a nested message where it parses as one, and as text where it
    is UTF-8 (both where both hold). For the rerun viewer's ``GetStateResponse`` (its Viewer Control
    API, ``WebHandle.viewer_state()``): the active recording's id, and each view of the blueprint
    with its class, name and origin."""
    out: set[str] = set()

    def varint(buf: bytes, i: int) -> tuple[int, int]:
        shift = value = 0
        while True:
            if i >= len(buf) or shift > 63:
                raise ValueError("truncated varint")
            b = buf[i]
            value |= (b & 0x7F) << shift
            i += 1
            if not b & 0x80:
                return value, i
            shift += 7

    def walk(buf: bytes, depth: int) -> bool:
        """True when ``buf`` parses as a whole message; its texts are added as they are found."""
        i, found = 0, []
        try:
            while i < len(buf):
                key, i = varint(buf, i)
                wire, field = key & 7, key >> 3
                if field == 0:
                    return False
                if wire == 0:
                    _, i = varint(buf, i)
                elif wire == 1:
                    i += 8
                elif wire == 5:
                    i += 4
                elif wire == 2:
                    size, i = varint(buf, i)
                    if i + size > len(buf):
                        return False
                    found.append(buf[i:i + size])
                    i += size
                else:
                    return False
            if i != len(buf):
                return False
        except ValueError:
            return False
        for part in found:
            try:
                text = part.decode("utf-8")
                if text.isprintable():
                    out.add(text)
            except UnicodeDecodeError:
                pass
            if depth < 12 and part:
                walk(part, depth + 1)
        return True

    walk(bytes(data), 0)
    return out
