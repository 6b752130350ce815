"""A real browser on the report: headless Chromium's screenshot and what it measured on the page.

``handtrack report --screenshot`` and the tests open the HTML page in
headless Chromium (Debian's ``chromium`` package; ``make system`` installs
it) through its plain command line, no driver library:

* :func:`screenshot`: ``chromium --headless --screenshot`` at a given window
  size (a PNG of the top of the page as a reader first sees it);
* :func:`measure_page`: a copy of the page with a small script appended is
  loaded with ``--dump-dom``; on the load event the script opens every
  ``<details>``, measures the page and writes the numbers into the DOM, which
  Chromium prints: each ``<img>``'s decoded size (``naturalWidth`` 0 = the
  image did not decode), the document's ``scrollWidth`` (wider than the
  window = something is clipped or needs horizontal scrolling) and the
  longest line of the rendered text (``innerText``).

Chromium runs with ``--no-sandbox``: as root (CI, containers) it refuses to
start otherwise, and containers often lack the namespaces its sandbox needs;
the page is a local file this program wrote, with no network access. A
private profile folder is used and removed each time.
"""

from __future__ import annotations

import html
import json
import os
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import HandtrackError

#: Executable names tried, in order (Debian's package installs ``chromium``).
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
#: Seconds a Chromium run may take before it is stopped.
TIMEOUT_S = 120.0

_MEASURE = """
<script>
addEventListener("load", () => {
  for (const d of document.querySelectorAll("details")) d.open = true;
  const lines = document.body.innerText.split("\\n");
  let longest = "";
  for (const line of lines) if (line.length > longest.length) longest = line;
  const result = {
    scroll_width: document.documentElement.scrollWidth,
    window_width: window.innerWidth,
    images: [...document.images].map(i => ({alt: i.alt, width: i.naturalWidth, height: i.naturalHeight})),
    longest_line: longest,
    lines: lines.length,
  };
  const out = document.createElement("pre");
  out.id = "handtrack-measured";
  out.textContent = JSON.stringify(result);
  document.body.appendChild(out);
});
</script>
"""


class BrowserError(HandtrackError):
    """Chromium is missing, or failed on a page."""


@dataclass
class PageMeasure:
    """What headless Chromium measured on a page, every ``<details>`` open."""

    scroll_width: int  # document.documentElement.scrollWidth, CSS pixels
    window_width: int  # window.innerWidth, CSS pixels
    images: list[dict]  # one {"alt", "width", "height"} per <img>, decoded size in pixels (0 = not decoded)
    longest_line: str  # the longest line of document.body.innerText
    lines: int  # lines of document.body.innerText


def find_chromium() -> str | None:
    """The path of a Chromium executable on PATH (or ``$CHROMIUM``), None if there is none."""
    for name in ((os.environ["CHROMIUM"],) if os.environ.get("CHROMIUM") else ()) + CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _run(args: list[str], what: Path, timeout_s: float) -> str:
    """Run headless Chromium with ``args`` and a private profile; its stdout. Raises :class:`BrowserError`."""
    exe = find_chromium()
    if exe is None:
        raise BrowserError("no Chromium to open it with (apt-get install chromium; or set CHROMIUM)", what)
    with tempfile.TemporaryDirectory(prefix="handtrack-chromium-") as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
               "--disable-extensions", "--disable-dev-shm-usage", f"--user-data-dir={profile}", *args]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # the browser and the helper processes it started
            proc.communicate()
            raise BrowserError(f"Chromium did not finish within {timeout_s:g} s", what) from None
    if proc.returncode != 0:
        last = next((line for line in reversed(err.strip().splitlines()) if line.strip()), "no message")
        raise BrowserError(f"Chromium failed (exit {proc.returncode}: {last[:200]})", what)
    return out


def screenshot(page: str | Path, png: str | Path, width: int = 1280, height: int = 1600,
               timeout_s: float = TIMEOUT_S) -> Path:
    """Write a PNG of ``page`` (an HTML file) as shown in a ``width`` x ``height`` window; returns ``png``."""
    page, png = Path(page).resolve(), Path(png).resolve()
    if not page.is_file():
        raise BrowserError("no such file", page)
    _run([f"--window-size={width},{height}", f"--screenshot={png}", page.as_uri()], page, timeout_s)
    if not png.is_file() or png.stat().st_size == 0:
        raise BrowserError("Chromium wrote no screenshot", png)
    return png


def measure_page(page: str | Path, width: int = 1280, height: int = 900, timeout_s: float = TIMEOUT_S) -> PageMeasure:
    """Load ``page`` in a ``width`` x ``height`` window and measure it (see the module doc)."""
    page = Path(page).resolve()
    if not page.is_file():
        raise BrowserError("no such file", page)
    text = page.read_text(encoding="utf-8")
    cut = text.rfind("</body>")
    probe = (text[:cut] + _MEASURE + text[cut:]) if cut >= 0 else text + _MEASURE
    with tempfile.TemporaryDirectory(prefix="handtrack-page-") as tmp:
        copy = Path(tmp) / page.name
        copy.write_text(probe, encoding="utf-8")
        dom = _run([f"--window-size={width},{height}", "--virtual-time-budget=10000", "--dump-dom", copy.as_uri()],
                   page, timeout_s)
    start = dom.find('<pre id="handtrack-measured">')
    end = dom.find("</pre>", start)
    if start < 0 or end < 0:
        raise BrowserError("the page's load event never ran (no measurement in Chromium's DOM)", page)
    found = json.loads(html.unescape(dom[start + len('<pre id="handtrack-measured">'):end]))
    return PageMeasure(**found)
