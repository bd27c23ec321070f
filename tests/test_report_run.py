"""The run report of a tiny real Reacher run (SAC 1500 steps, diagnosed): the sentences that open it,
its diagnostics figures and its PREF | GT animations, checked in the files and in headless Chromium
(skipped when Chromium is not installed)."""

import json
import re
from html import unescape
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from misreward import pipeline
from misreward.diagnostics import diagnose_run
from misreward.policy.algorithms import RLConfig
from misreward.reports.rollouts import clip_plan, side_by_side_gif
from misreward.reports.run_report import summary_sentences, verdict_sentence, write_report
from misreward.reward.train import RewardConfig

from browser import chromium, needs_chromium, seen

TINY = dict(size=12, n_val=6, n_test=6, eval_episodes=4, expert=RLConfig("sac", 1500), rl=RLConfig("sac", 1500),
            reward=RewardConfig(max_epochs=5), feature_sets=("full", "causal"))
PANEL = 240  # rollouts' default frame size


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("run_report")
    results = pipeline.run(pipeline.preset("quick", **TINY), root, "tiny")
    run_dir = root / "runs" / "tiny"
    diagnose_run(run_dir, bootstrap=50, epic_samples=512, kl_trajectories=20)
    return results, run_dir, write_report(results, run_dir)


def test_report_opens_with_sentences_from_the_numbers(run):
    results, run_dir, html = run
    text = html.read_text()
    lead = unescape(re.search(r'<div class="lead">(.*?)</div>', text, re.S).group(1))
    diag = json.loads((run_dir / "diagnostics" / "diagnostics.json").read_text())
    sentences = summary_sentences(results, diag)
    assert sentences[0].startswith("Trained on reacher with 1 seed") and "SAC, 1,500 steps" in sentences[0]
    for s in sentences:  # the terminal's sentences are the report's
        assert s in lead
        assert s in (run_dir / "report.md").read_text()
    for name, agg in results["groups"].items():
        line = next(s for s in sentences if s.startswith(f"{name}: "))
        assert ("not misidentified" in line) != bool(agg["misidentified"])
        assert f"test accuracy {agg['test_acc']:.3f}" in line
    # animations and diagnostics are described too: episodes per side, top saliency features, EPIC
    assert "The animations play PREF (left) and GT (right) from the same 3 start states" in lead
    assert re.search(r"PREF succeeds in [0-3]/3", lead)
    top = diag["rows"][0]["saliency"]["pref"]["ranking"][0]
    assert f"Diagnostics of full (seed 0): the reward leans most on {top}" in lead and "EPIC distance" in lead
    sup = diag["rows"][0]["support"]
    assert (f"{100 * sup['pref']['any_input']:.0f}% of PREF's steps (GT's: {100 * sup['gt']['any_input']:.0f}%) leave the "
            "range its inputs took in the reward-learning data") in lead
    # every diagnostics figure is on the page, copied next to it
    for r in diag["rows"]:
        for key in ("saliency_pref", "saliency_gt", "spread", "scatter"):
            assert f'src="media/run_{r["figures"][key]}"' in text
    for ref in re.findall(r'src="([^"]+)"', text):
        assert (run_dir / ref).is_file(), ref
    # Table 1, with the sampled-action columns when the run evaluated its policies that way too
    sampled = all("true_pref_stoch" in g for g in results["groups"].values())
    assert "<th>Test acc</th>" in text and ("True PREF (sampled)" in text) == sampled
    assert (run_dir / "returns.png").is_file()
    assert Image.open(run_dir / "pref_vs_gt_full.png").size == (2 * PANEL + 4, 3 * PANEL + 8)


def _frames(path: Path) -> list[np.ndarray]:
    im = Image.open(path)
    out = []
    for t in range(im.n_frames):
        im.seek(t)
        out.append(np.asarray(im.convert("RGB"), dtype=np.int16))
    return out


def _arm(panel: np.ndarray) -> np.ndarray:
    """Reacher's arm (blue-green links) against the grey floor, seen from above."""
    return (panel[..., 2] - panel[..., 0]) > 30


def test_animations_show_the_agent_moving(run):
    results, run_dir, _ = run
    gifs = sorted((run_dir / "media").glob("rollout_*.gif"))
    assert len(gifs) == 2  # one per feature set
    assert all(g.stat().st_size < 3_000_000 for g in gifs)
    frames = _frames(gifs[0])
    assert frames[0].shape == (PANEL, 2 * PANEL + 4, 3)
    assert len(frames) > 3 * 30  # 3 episodes (identical held frames are merged by the GIF writer)
    for side in (slice(0, PANEL), slice(PANEL + 4, None)):  # PREF, then GT
        moving = 0
        for a, b in zip(frames, frames[1:]):
            pa, pb = a[18:, side], b[18:, side]  # below the label bar
            arm = _arm(pa)
            assert arm.mean() > 0.008, "the arm should be large in the frame (top-down close-up)"
            ys, xs = np.nonzero(arm | _arm(pb))
            box = (slice(max(ys.min() - 8, 0), ys.max() + 8), slice(max(xs.min() - 8, 0), xs.max() + 8))
            moving += np.abs(pa[box] - pb[box]).mean() > 0.5
        assert moving > 0.6 * (len(frames) - 1), "the agent should move between consecutive frames"
    # both panels start from the same state: the reset frames agree (up to palette quantisation)
    assert np.abs(frames[0][18:, :PANEL] - frames[0][18:, PANEL + 4:]).mean() < 3.0


def test_clip_plan_and_a_scripted_policy_gif(tmp_path):
    assert clip_plan(50) == (3, 1) and clip_plan(200) == (1, 2) and clip_plan(1000) == (1, 9)
    still, spin = (lambda obs: np.zeros(2, np.float32)), (lambda obs: np.array([1.0, 0.0], np.float32))
    out = side_by_side_gif("reacher", spin, still, tmp_path / "clip.gif", seed=3, episodes=2)
    assert [e["seed"] for e in out["episodes"]] == [3, 4] and out["success_pref"] == 0.0
    assert Image.open(out["still"]).size == (2 * PANEL + 4, 2 * PANEL + 4)  # each episode's end, one row each
    frames = _frames(tmp_path / "clip.gif")
    # the spinning arm (left) changes every frame; the arm under zero torque (right) barely moves
    left = np.mean([np.abs(a[18:, :PANEL] - b[18:, :PANEL]).mean() for a, b in zip(frames, frames[1:])])
    right = np.mean([np.abs(a[18:, PANEL + 4:] - b[18:, PANEL + 4:]).mean() for a, b in zip(frames, frames[1:])])
    assert left > 3 * right


def test_verdict_sentence_names_the_conditions():
    # the demo's per-pair `full` row (docs/results.md): return mostly recovered, success lost, reward prefers PREF
    agg = {"n_seeds": 3, "misidentified_seeds": 2, "test_acc": 0.949, "recovered_fraction": 0.88, "learned_pref": 5.58,
           "learned_gt": 2.06, "success_pref": 0.10, "success_gt": 0.86, "return_far_below_gt": False,
           "success_far_below_gt": True, "high_test_accuracy": True, "pref_far_below_gt": True, "reward_prefers_pref": True,
           "misidentified": True, "evaluation": "deterministic", "some_future_number": 1.5}
    s = verdict_sentence("full", agg)
    assert s.startswith("full: misidentified (2/3 seeds, deterministic evaluation): the reward generalises in "
                        "distribution (test accuracy 0.949 ≥ 0.85)")
    assert "PREF does far worse than GT under the true reward: it succeeds 0.10 of the time against GT's 0.86" in s
    assert "learned return PREF 5.58 vs GT 2.06" in s
    assert "88%" not in s  # the part that did not hold is not given as a reason
    s = verdict_sentence("causal", {**agg, "reward_prefers_pref": False, "success_far_below_gt": False,
                                    "pref_far_below_gt": False, "misidentified": False, "misidentified_seeds": 0})
    assert s.startswith("causal: not misidentified (0/3 seeds, deterministic evaluation): the reward generalises")
    assert ", but PREF is not far below GT: it recovers 88% of GT's true-return gain over a random policy (≥ 50%) and " \
           "it succeeds 0.10 of the time" in s and "the learned reward ranks GT first" in s
    # a condition the report does not know is still named
    assert "new sign: yes" in verdict_sentence("x", {**agg, "new_sign": True})


@needs_chromium
def test_run_report_in_headless_chromium(run, tmp_path):
    _, run_dir, html = run
    shown = seen(html)
    assert shown["lead"].startswith("Trained on reacher") and "misidentified" in shown["lead"] and "EPIC distance" in shown["lead"]
    sizes = {src: (w, h) for src, w, h in shown["images"]}
    gifs = [s for s in sizes if s.endswith(".gif")]
    assert len(gifs) == 2 and all(sizes[g] == (2 * PANEL + 4, PANEL) for g in gifs)
    assert sum("saliency_pref" in s for s in sizes) == 2 and all(w > 100 and h > 100 for w, h in sizes.values())
    # what the page looks like: the first animation sits near the top, the arm visible in it
    png = tmp_path / "page.png"
    proc = chromium(f"--screenshot={png}", "--window-size=1200,1400", html.resolve().as_uri())
    assert png.exists(), proc.stderr[-2000:]
    assert "ERR_FILE_NOT_FOUND" not in proc.stderr
    shot = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    assert _arm(shot).sum() > 500  # Reacher's arm drawn on screen, from the GIF
