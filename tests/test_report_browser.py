"""report.html in headless Chromium: renders without console errors, every figure loads.

Driven through the chromium command line only (no extra Python package):

* ``--dump-dom`` of an instrumented copy: a small script, injected first into ``<head>``,
  records JavaScript errors, failed resource loads and ``console.error`` calls, and after the
  ``load`` event writes every image's ``naturalWidth`` and the page geometry into the DOM;
* ``--enable-logging=stderr`` on the unmodified report: Chromium logs every console message of the
  page (the report has no scripts, so there must be none);
* ``--screenshot`` of the unmodified report at desktop and phone width, kept in
  ``test-artifacts/`` (gitignored) for people to look at.

Skipped, with the reason, only when no chromium executable is installed (Debian: ``apt-get install
chromium``; CI installs it).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from helpers.synthetic_products import shared_full_report

pytestmark = pytest.mark.browser

ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
CHROMIUM = next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser",
                                                         "google-chrome")) if p), None)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", "--mute-audio"]

PROBE = """<script>
window.__qa = {errors: []};
window.addEventListener('error', function (e) {
  var t = e.target;
  window.__qa.errors.push(t && t !== window && (t.src || t.href)
    ? 'resource failed: ' + String(t.src || t.href).slice(0, 80) : 'error: ' + e.message);
}, true);
(function () {
  var orig = console.error;
  console.error = function () {
    window.__qa.errors.push('console.error: ' + Array.prototype.join.call(arguments, ' '));
    return orig.apply(console, arguments);
  };
})();
window.addEventListener('load', function () {
  var imgs = Array.prototype.map.call(document.images, function (i) {
    return {alt: i.alt, naturalWidth: i.naturalWidth, naturalHeight: i.naturalHeight,
            complete: i.complete, shownWidth: i.getBoundingClientRect().width};
  });
  var out = document.createElement('pre');
  out.id = '__qa_result';
  out.textContent = JSON.stringify({errors: window.__qa.errors, images: imgs,
    innerWidth: window.innerWidth, scrollWidth: document.documentElement.scrollWidth,
    scrollHeight: document.documentElement.scrollHeight,
    sections: document.querySelectorAll('section h2').length});
  document.body.appendChild(out);
});
</script>"""


def _run(args: list[str], tmp: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    profile = tmp / f"profile-{len(list(tmp.iterdir()))}"
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=timeout, check=False)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium)")
    _, result = shared_full_report(tmp_path_factory)
    return result.html_path


def _probe(report: Path, tmp: Path, size: str) -> dict:
    html = report.read_text(encoding="utf-8")
    probe = tmp / f"probe-{size.replace(',', 'x')}.html"
    probe.write_text(html.replace("<head>", "<head>" + PROBE, 1), encoding="utf-8")
    proc = _run([f"--window-size={size}", "--virtual-time-budget=15000", "--dump-dom",
                 probe.as_uri()], tmp)
    m = re.search(r'<pre id="__qa_result">(.*?)</pre>', proc.stdout, re.S)
    assert m, f"no probe result from chromium (exit {proc.returncode}): {proc.stderr[-2000:]}"
    return json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&")
                      .replace("&lt;", "<").replace("&gt;", ">"))


def test_report_has_no_external_references(report):
    html = report.read_text(encoding="utf-8")
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", html)
    assert "<script" not in html and "@import" not in html


@pytest.mark.parametrize("size", ["1280,900", "390,844"], ids=["desktop", "phone"])
def test_renders_without_errors_and_every_figure_loads(report, tmp_path, size):
    res = _probe(report, tmp_path, size)
    assert res["errors"] == []
    assert res["sections"] == 7
    assert len(res["images"]) >= 7
    for img in res["images"]:
        assert img["complete"] and img["naturalWidth"] > 0 and img["naturalHeight"] > 0, img
        # figures scale to the page: never wider than the viewport
        assert 0 < img["shownWidth"] <= res["innerWidth"], img
    # no sideways scrolling of the page itself (wide tables scroll in their own box)
    assert res["scrollWidth"] <= res["innerWidth"] + 1, res


def test_console_is_clean_and_screenshots_are_kept(report, tmp_path):
    ARTIFACTS.mkdir(exist_ok=True)
    shots = {"report-desktop.png": "1280,2400", "report-phone.png": "390,1800"}
    for name, size in shots.items():
        out = ARTIFACTS / name
        out.unlink(missing_ok=True)
        proc = _run(["--enable-logging=stderr", "--v=0", f"--window-size={size}",
                     "--virtual-time-budget=15000", f"--screenshot={out}", report.as_uri()],
                    tmp_path)
        console = [ln for ln in proc.stderr.splitlines() if "CONSOLE" in ln]
        assert console == [], console
        assert out.exists() and out.stat().st_size > 20_000, proc.stderr[-2000:]
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    shutil.copyfile(report, ARTIFACTS / "report.html")
