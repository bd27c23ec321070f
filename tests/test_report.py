"""``misreward report`` for real: a tiny study's pages, figures and PREF|GT rollout GIFs, checked in
a headless Chromium (skipped when Chromium is not installed)."""

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from misreward import cli, pipeline
from misreward.errors import MisrewardError
from misreward.policy.algorithms import RLConfig
from misreward.reports.html import render
from misreward.reward.train import RewardConfig
from misreward.studies import run_study

TINY = dict(size=12, n_val=6, n_test=6, eval_episodes=4, expert=RLConfig("sac", 1500), rl=RLConfig("sac", 1500),
            reward=RewardConfig(max_epochs=5))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    res = run_study("distractors", root, base=pipeline.preset("quick", **TINY), workers=0,
                    diagnostics={"bootstrap": 50, "epic_samples": 512, "kl_trajectories": 20},
                    overrides={"size": [12], "feature_set": ["full"], "distractors_kept": [0, 4]})
    assert res.ok and len(res.finished) == 3
    assert cli.main(["report", str(root)]) == 0
    return root, root / "report"


def test_pages_link_only_existing_local_files(report):
    root, rep = report
    pages = sorted(rep.glob("*.html"))
    names = {p.name for p in pages}
    assert "index.html" in names and "study_distractors.html" in names
    assert len([n for n in names if n.startswith("run_")]) == 3  # one page per cell run
    for page in pages:
        text = page.read_text()
        assert "http://" not in text and "https://" not in text and "<script" not in text
        for ref in re.findall(r'(?:src|href)="([^"]+)"', text):
            assert (rep / ref).is_file(), f"{page.name} links missing {ref}"
    study = (rep / "study_distractors.html").read_text()
    assert "Table 1 per cell group" in study and "EPIC RewL" in study
    assert "study_distractors_sensitivity.png" in study and "study_distractors_bars.png" in study
    assert len(set(re.findall(r'src="(media/rollout_[^"]+\.gif)"', study))) == 3  # one PREF|GT GIF per group
    assert len(re.findall(r'src="media/[^"]+_saliency_pref\.png"', study)) == 3


def test_rollout_gifs_show_pref_and_gt_side_by_side(report):
    _, rep = report
    gifs = sorted((rep / "media").glob("rollout_*.gif"))
    assert len(gifs) == 3
    im = Image.open(gifs[0])
    # Reacher: 3 episodes of the reset frame and 50 steps, each end held (the GIF writer merges
    # identical frames, so the held ones and any still steps count once)
    assert 3 * 30 < im.n_frames <= 3 * 51
    w, h = im.size
    assert w == 2 * h + 4
    im.seek(30)
    frame = np.asarray(im.convert("RGB"), dtype=float)
    left, right = frame[20:, :h], frame[20:, h + 4:]
    assert left.std() > 5 and right.std() > 5  # both panels rendered a scene, not a blank
    # GT is shared by the cells and both panels start from the same reset: in the last frame the GT
    # panels of two GIFs agree (up to GIF palette quantisation), and each GIF's PREF and GT panels
    # started equal (frame 0, same episode seed).
    def frame(path, t):
        g = Image.open(path)
        g.seek(t % g.n_frames)
        return np.asarray(g.convert("RGB"), dtype=float)

    a, b = frame(gifs[0], -1), frame(gifs[1], -1)
    assert np.abs(a[20:, h + 4:] - b[20:, h + 4:]).mean() < 3.0
    f0 = frame(gifs[0], 0)
    assert np.abs(f0[20:, :h] - f0[20:, h + 4:]).mean() < 3.0


def test_report_of_one_run_directory_and_bad_input(report, tmp_path):
    root, _ = report
    run_dir = next((root / "runs" / "distractors").iterdir())
    index = render(run_dir, tmp_path / "one", gifs=False)
    assert index.exists() and len(list((tmp_path / "one").glob("run_*.html"))) == 1
    with pytest.raises(MisrewardError, match="nothing to report"):
        render(tmp_path / "one")
    assert cli.main(["report", str(tmp_path / "missing")]) == 2


def _screenshot(url: str, png: Path):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tempfile.mkdtemp()}",
           "--enable-logging=stderr", "--v=0", f"--screenshot={png}", "--window-size=1200,2000", url]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")
def test_study_page_renders_in_headless_chromium(report, tmp_path):
    _, rep = report
    for page in ("study_distractors.html", "index.html"):
        png = tmp_path / f"{page}.png"
        proc = _screenshot((rep / page).resolve().as_uri(), png)
        assert png.exists(), proc.stderr[-2000:]
        log = proc.stderr
        assert "Uncaught" not in log and "ERR_FILE_NOT_FOUND" not in log, log[-2000:]
        pixels = np.asarray(Image.open(png).convert("RGB"), dtype=float)
        assert pixels.shape[:2] == (2000, 1200)
        if page.startswith("study"):
            assert pixels.std() > 20  # tables and figures, not a blank page
            # coloured pixels (the red/blue bars, the rollout frames) fill a real part of the page
            colour = (pixels.max(axis=2) - pixels.min(axis=2)) > 60
            assert colour.mean() > 0.02
