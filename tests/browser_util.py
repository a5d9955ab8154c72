"""Render an HTML file in headless Chromium and report what a reader would see: every image decoded
or not, the tables and the headings. Used by the report tests; Chromium is optional (docs/development.md)."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

#: Where to look for a Chromium binary (Debian's package installs `chromium`); LVADCORE_CHROMIUM wins.
CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")

#: Run in the page once everything has loaded: the facts, as JSON in a <pre> that --dump-dom prints.
#: A known-broken image (`#lvadcore-control`) shows that a failed image is seen as one.
_PROBE = """
<img id="lvadcore-control" alt="" src="data:image/png;base64,AAAA">
<script>
window.addEventListener("load", function () {
  function ok(img) { return img.complete && img.naturalWidth > 0 && img.naturalHeight > 0; }
  var imgs = Array.prototype.slice.call(document.images).filter(function (i) {
    return i.id !== "lvadcore-control";
  });
  var tables = Array.prototype.slice.call(document.querySelectorAll("table"));
  var facts = {
    images: imgs.length,
    loaded: imgs.filter(ok).length,
    widths: imgs.map(function (i) { return i.naturalWidth; }),
    control_loaded: ok(document.getElementById("lvadcore-control")),
    tables: tables.map(function (t) { return t.rows.length; }),
    headings: Array.prototype.slice.call(document.querySelectorAll("h1, h2, h3")).map(function (h) {
      return h.textContent.trim();
    })
  };
  var pre = document.createElement("pre");
  pre.id = "lvadcore-facts";
  pre.textContent = JSON.stringify(facts);
  document.body.appendChild(pre);
});
</script>
"""


def chromium() -> str | None:
    """The path of a Chromium binary, or None."""
    env = os.environ.get("LVADCORE_CHROMIUM")
    if env:
        return shutil.which(env) or (env if Path(env).is_file() else None)
    for name in CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    return None


def render(page: Path, binary: str, timeout: float = 60.0) -> dict[str, Any]:
    """Open a copy of `page` (with the probe added) in headless Chromium; the probe's facts."""
    with tempfile.TemporaryDirectory(prefix="lvadcore-browser-") as tmp:
        probe = Path(tmp) / "page.html"
        text = page.read_text(encoding="utf-8")
        probe.write_text(text.replace("</body>", _PROBE + "</body>", 1), encoding="utf-8")
        argv = [
            binary,
            "--headless",
            "--no-sandbox",  # as root (CI), Chromium refuses to start sandboxed
            "--disable-gpu",
            "--no-first-run",
            f"--user-data-dir={tmp}/profile",
            "--virtual-time-budget=10000",  # let the load event fire before the DOM is dumped
            "--dump-dom",
            probe.as_uri(),
        ]
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    found = re.search(r'<pre id="lvadcore-facts">(.*?)</pre>', proc.stdout, flags=re.S)
    if found is None:
        raise AssertionError(f"chromium printed no facts (exit {proc.returncode}): {proc.stderr[-2000:]}")
    facts: dict[str, Any] = json.loads(html.unescape(found.group(1)))
    return facts
