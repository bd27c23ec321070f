"""Headless Chromium for the report tests: what a page looks like once the browser has loaded it.
Tests that use it (``needs_chromium``) skip where Chromium is not installed, and fail under
``CI=true``, where the browser is part of the suite (``.ci/run`` installs it)."""

import json
import os
import re
import shutil
import subprocess
import tempfile
from html import unescape
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CI = os.environ.get("CI", "").lower() == "true"
MISSING = "chromium is not installed (apt-get install -y chromium)"


def needs_chromium(test):
    """``test`` as it is where Chromium is installed; else skipped, or under ``CI=true`` failed at
    once in one line (before its fixtures build anything)."""
    if CHROMIUM:
        return test
    if not CI:
        return pytest.mark.skip(reason=MISSING)(test)

    def fail():
        pytest.fail(f"CI=true: {MISSING}", pytrace=False)
    fail.__name__, fail.__doc__ = test.__name__, test.__doc__
    return fail


def chromium(*args: str) -> subprocess.CompletedProcess:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tempfile.mkdtemp()}",
           "--allow-file-access-from-files", "--virtual-time-budget=5000", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def screenshot(page: Path, png: Path, width: int = 1200, height: int = 2000) -> Path:
    """``chromium --headless --screenshot`` of ``page`` at ``width`` x ``height`` into ``png``."""
    proc = chromium(f"--screenshot={png}", f"--window-size={width},{height}", page.resolve().as_uri())
    assert png.exists() and "ERR_FILE_NOT_FOUND" not in proc.stderr, proc.stderr[-2000:]
    return png


def seen(page: Path, *selectors: str) -> dict:
    """Load ``page`` in Chromium and return what it laid out: per selector (default ``.lead``) the
    text and the top edge (px from the page's top) of each element it matches, each table's text,
    and each image's src, decoded size (0 x 0 for one that did not load) and top edge. The pages
    have no scripts; a copy beside the page with one appended reads them after the load event."""
    selectors = selectors or (".lead",)
    probe = page.with_name(f".probe_{page.name}")
    probe.write_text(page.read_text().replace("</body>", f"""<pre id="seen"></pre><script>
window.addEventListener('load', () => {{
  const top = e => e.getBoundingClientRect().top + window.scrollY;
  const all = s => [...document.querySelectorAll(s)].filter(e => e.id !== 'seen');
  document.getElementById('seen').textContent = JSON.stringify({{
    text: Object.fromEntries({json.dumps(selectors)}.map(s => [s, all(s).map(e => e.innerText)])),
    top: Object.fromEntries({json.dumps(selectors)}.map(s => [s, all(s).map(top)])),
    tables: all('table').map(t => t.innerText),
    images: [...document.images].map(i => [i.getAttribute('src'), i.naturalWidth, i.naturalHeight, top(i)])}}); }});
</script></body>"""))
    try:
        proc = chromium("--dump-dom", probe.resolve().as_uri())
    finally:
        probe.unlink()
    found = re.search(r'<pre id="seen">(.*?)</pre>', proc.stdout, re.S)
    assert found and found.group(1), f"Chromium laid out nothing: {proc.stderr[-2000:]}"
    return json.loads(unescape(found.group(1)))
