"""The HTML feedback page in a real browser: headless Chromium (Debian ``chromium``; ``.ci/run``
installs it when missing) renders a really graded page. The student's and the reference
figure must decode (``naturalWidth`` > 0, read back by a small onload script through
``--dump-dom``), the table must show every check, and a screenshot is written under the
test's temp folder."""
from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from grader import report
from grader.grade import Options, grade_notebook

REPO = Path(__file__).resolve().parent.parent
SOLUTION = REPO / "solutions" / "03_gravity_comp_lab.ipynb"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (`apt-get install -y chromium`; .ci/run does)")]

PROBE = """<script>
window.addEventListener("load", () => {
  const imgs = [...document.images].map(i => ({src: i.getAttribute("src"), cls: i.className,
      complete: i.complete, w: i.naturalWidth, h: i.naturalHeight}));
  const rows = [...document.querySelectorAll("#checks tr.check")].map(r => r.dataset.check);
  const p = document.createElement("pre");
  p.id = "day4-probe";
  p.textContent = JSON.stringify({imgs, rows});
  document.body.appendChild(p);
});
</script>
"""


def chromium(*args: str, profile: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", "--hide-scrollbars", f"--user-data-dir={profile}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def graded_page(tmp_path_factory) -> tuple[Path, object]:
    folder = tmp_path_factory.mktemp("html")
    sub = folder / "alice"
    sub.mkdir()
    shutil.copy(SOLUTION, sub / SOLUTION.name)
    r = grade_notebook(sub / SOLUTION.name, "alice", Options(keep_figures=True))
    assert r.grader_error is None, r.errors
    pages = report.write_html([r], folder / "html")
    return pages[0], r


def test_page_renders_figures_and_every_check(graded_page, tmp_path):
    page, r = graded_page
    probe = page.with_name("probe-" + page.name)
    probe.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    proc = chromium("--virtual-time-budget=15000", "--dump-dom", probe.as_uri(), profile=tmp_path / "profile")
    m = re.search(r'<pre id="day4-probe">(.*?)</pre>', proc.stdout, re.S)
    assert m, f"no probe output from chromium (exit {proc.returncode}): {proc.stderr[-2000:]}"
    got = json.loads(html.unescape(m.group(1)))
    imgs = {i["cls"]: i for i in got["imgs"]}
    assert set(imgs) == {"student", "reference"}, got["imgs"]
    for kind, i in imgs.items():
        assert i["complete"] and i["w"] > 100 and i["h"] > 100, f"the {kind} figure did not load: {i}"
        assert (page.parent / i["src"]).is_file()
    assert got["rows"] == [c.id for c in r.checks]          # the table shows every check, in order
    shot = tmp_path / "feedback.png"
    proc = chromium(f"--screenshot={shot}", "--window-size=1280,2200", "--virtual-time-budget=15000",
                    page.as_uri(), profile=tmp_path / "profile2")
    assert shot.is_file() and shot.stat().st_size > 20_000, proc.stderr[-2000:]
    from PIL import Image

    with Image.open(shot) as im:
        assert im.size == (1280, 2200)
        # not a blank page: many distinct colours (text, table, two plots)
        assert len(im.convert("RGB").resize((320, 550)).getcolors(1 << 20) or []) > 200


def test_index_page_links_load_in_the_browser(graded_page, tmp_path):
    page, r = graded_page
    index = page.parent / "index.html"
    proc = chromium("--virtual-time-budget=5000", "--dump-dom", index.as_uri(), profile=tmp_path / "profile")
    assert f'href="{page.name}"' in proc.stdout, proc.stderr[-2000:]
    assert "alice" in proc.stdout
