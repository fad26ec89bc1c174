"""report.html in a real browser: headless Chromium loads it offline; every figure decodes and every table is there.

The report itself has no script.  The test loads a copy with one appended script that, after the
load event, writes what the browser sees (each <img>: complete, naturalWidth, naturalHeight; each
table: id and row count) into the DOM, and reads it back with ``--dump-dom``.  The network is cut
(``--host-resolver-rules``), so anything the page would fetch from outside fails to load.
"""

import json
import re
import shutil
import subprocess

import pytest

import pkmerror as pe
from pkmerror.report.figures import FIGURES

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")

PROBE = """
<script>
window.addEventListener("load", function () {
  var images = Array.prototype.map.call(document.images, function (img) {
    return {alt: img.alt, complete: img.complete, width: img.naturalWidth, height: img.naturalHeight,
            shown: img.getBoundingClientRect().width};
  });
  var tables = Array.prototype.map.call(document.querySelectorAll("table"), function (t) {
    return {id: t.id, rows: t.rows.length};
  });
  var out = document.createElement("pre");
  out.id = "browser-check";
  out.textContent = JSON.stringify({images: images, tables: tables, title: document.title});
  document.body.appendChild(out);
});
</script>
"""


def _chromium():
    for name in CHROMIUM_CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="module")
def report(head, tmp_path_factory):
    out = tmp_path_factory.mktemp("browser-report")
    pe.Study(head, workspace=dict(slices=3, rays=16, grid_step_deg=10.0)).run(
        samples=2000, seed=1, mc_poses=4, exact_poses=2, out=out, progress=False)
    return out / "report.html"


def test_report_is_self_contained(report):
    page = report.read_text(encoding="utf-8")
    # nothing loaded from elsewhere: no external src/href, no stylesheet links, no script
    assert not re.search(r'(src|href)\s*=\s*"(?!data:|#)', page)
    assert "<link" not in page and "<script" not in page and "@import" not in page
    assert page.count('src="data:image/png;base64,') == len(FIGURES)


def test_report_renders_in_headless_chromium(report, tmp_path):
    browser = _chromium()
    if browser is None:
        pytest.skip("headless Chromium not found (Debian package 'chromium'; .ci/run installs it)")
    probe = tmp_path / "probe.html"
    probe.write_text(report.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"), encoding="utf-8")
    profile = tmp_path / "profile"
    command = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
               "--host-resolver-rules=MAP * ~NOTFOUND", "--virtual-time-budget=10000", "--window-size=1400,1000",
               "--dump-dom", probe.as_uri()]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:   # pragma: no cover - environment
        pytest.skip(f"headless Chromium could not run: {exc}")
    match = re.search(r'<pre id="browser-check">(.*?)</pre>', done.stdout, re.S)
    assert match, f"no probe output from Chromium (exit {done.returncode}): {done.stderr[-500:]}"
    seen = json.loads(match.group(1).replace("&quot;", '"').replace("&lt;", "<").replace("&gt;", ">")
                      .replace("&amp;", "&"))
    assert seen["title"] == "pkmerror report: 2pru-1prs"
    images = {img["alt"]: img for img in seen["images"]}
    assert set(images) == set(FIGURES)
    for name, img in images.items():
        assert img["complete"] and img["width"] > 100 and img["height"] > 100, f"figure {name} did not decode: {img}"
        assert img["shown"] > 0, f"figure {name} is not laid out"
    tables = {t["id"]: t["rows"] for t in seen["tables"] if t["id"]}
    for name in ("summary", "parameters", "table4_sensitivity", "identifiability", "table8_limb_deviation",
                 "table9_terminal_deviation", "montecarlo_check", "exact_check", "timings"):
        assert tables.get(f"table-{name}", 0) >= 2, f"table {name} missing or empty: {tables}"
    assert tables["table-table8_limb_deviation"] == 4      # header + 3 limbs
