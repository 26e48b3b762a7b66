"""The leaderboard page in a real headless browser (Debian's chromium; .ci/browser.sh installs it).

Two synthetic scored runs (with meshes and F-score curves) and the published ObMan rows are
written to a page; chromium loads it from file:// with the network disabled, and the test
reads back the DOM (table rows, decoded images) and a screenshot (not blank).
"""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from hoeval.report import build_leaderboard
from conftest import two_runs

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (run .ci/browser.sh)")


def _chromium(tmp_path, url: str, *mode: str) -> subprocess.CompletedProcess:
    profile = tmp_path / "profile"
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={profile}", "--window-size=1280,2000", *mode, url]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=90)


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    root = tmp_path_factory.mktemp("browser")
    a, b, _, _ = two_runs(root, n=10, meshes=True, curve=True)
    build_leaderboard([a, b], root / "lb", published="obman", n_boot=300, gallery_k=2,
                      progress=False)
    return root, (root / "lb" / "leaderboard.html").resolve().as_uri()


def test_dom_has_table_rows_and_decoded_images(page):
    root, url = page
    res = _chromium(root, url, "--virtual-time-budget=5000", "--dump-dom")
    assert res.returncode == 0, res.stderr[-2000:]
    dom = res.stdout
    table = re.search(r'<table id="leaderboard">(.*?)</table>', dom, re.S)
    assert table, "leaderboard table missing from the DOM"
    names = re.findall(r'<tr class="[^"]*" data-name="([^"]+)" data-kind="(\w+)"', table.group(1))
    assert [n for n, _ in names][-2:] == ["runA", "runB"]
    assert [k for _, k in names] == ["published"] * 5 + ["run"] * 2
    assert "gSDF" in [n for n, _ in names]
    decoded = re.search(r'data-images-decoded="(\d+)/(\d+)"', dom)
    assert decoded, "the page's load script did not run"
    ok, total = map(int, decoded.groups())
    assert total == 4 and ok == total   # distributions, F-score curve, two galleries


def test_screenshot_is_not_blank(page):
    import matplotlib.image as mpimg

    root, url = page
    shot = root / "shot.png"
    res = _chromium(root, url, f"--screenshot={shot}")
    assert res.returncode == 0 and shot.exists(), res.stderr[-2000:]
    img = mpimg.imread(shot)
    assert img.shape[:2] == (2000, 1280)
    gray = img[..., :3].mean(axis=2)
    assert gray.std() > 0.05                      # text, table and plots, not a flat page
    assert (gray < 0.5).mean() > 0.005            # dark pixels: text and plot lines drawn
    top = gray[:300]
    assert top.std() > 0.05                       # the title and table are at the top
