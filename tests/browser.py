"""Headless Chromium for the report tests: what a page looks like once the browser has loaded it.
Tests that use it skip where Chromium is not installed (``needs_chromium``)."""

import json
import re
import shutil
import subprocess
import tempfile
from html import unescape
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")


def chromium(*args: str) -> subprocess.CompletedProcess:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tempfile.mkdtemp()}",
           "--allow-file-access-from-files", "--virtual-time-budget=5000", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def seen(page: Path, selector: str = ".lead") -> dict:
    """Load ``page`` in Chromium and return what it laid out: the text of ``selector`` and each
    image's src with its decoded size (0 x 0 for an image that did not load). The pages have no
    scripts; a copy beside the page with one appended reads them after the load event."""
    probe = page.with_name(f".probe_{page.name}")
    probe.write_text(page.read_text().replace("</body>", f"""<pre id="seen"></pre><script>
window.addEventListener('load', () => {{ const lead = document.querySelector({json.dumps(selector)});
  document.getElementById('seen').textContent = JSON.stringify({{lead: lead ? lead.innerText : null,
  images: [...document.images].map(i => [i.getAttribute('src'), i.naturalWidth, i.naturalHeight])}}); }});
</script></body>"""))
    try:
        proc = chromium("--dump-dom", probe.resolve().as_uri())
    finally:
        probe.unlink()
    found = re.search(r'<pre id="seen">(.*?)</pre>', proc.stdout, re.S)
    assert found and found.group(1), f"Chromium laid out nothing: {proc.stderr[-2000:]}"
    return json.loads(unescape(found.group(1)))
