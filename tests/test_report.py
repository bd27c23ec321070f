"""``misreward report`` for real: a tiny study's pages, its verdict lines, tables, figures, the PREF|GT
rollout GIFs of its most and least confused cells and its sentences, checked in the files and in a
headless Chromium (``browser.needs_chromium``)."""

import re
from html import unescape

import numpy as np
import pytest
from PIL import Image

from misreward import cli, pipeline
from misreward.errors import MisrewardError
from misreward.policy.config import RLConfig
from misreward.reports.html import render
from misreward.reward.train import RewardConfig
from misreward.studies import run_study

from browser import needs_chromium, screenshot, seen

TINY = dict(size=12, n_val=6, n_test=6, eval_episodes=4, expert=RLConfig("sac", 1500), rl=RLConfig("sac", 1500),
            reward=RewardConfig(max_epochs=5))


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    res = run_study("distractors", root, base=pipeline.preset("quick", **TINY), workers=0,
                    diagnostics={"bootstrap": 50, "epic_samples": 512, "kl_trajectories": 20},
                    overrides={"size": [12], "feature_set": ["full"], "distractors_kept": [0, 8]})
    assert res.ok and len(res.finished) == 3  # k = 8 is `full` again: two rewards and PREF policies to train
    run_study("distractors", root, base=pipeline.preset("quick", **TINY), workers=0, screen=True,
              diagnostics={"bootstrap": 50, "epic_samples": 512, "probe_episodes": 2},
              overrides={"size": [12], "feature_set": ["full"], "distractors_kept": [0, 8]})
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
    assert "Table 1 per cell group" in study and "EPIC RewL" in study and "Every cell" in study
    assert "study_distractors_sensitivity.png" in study and "study_distractors_bars.png" in study
    # the most and least confused cells, animated, with their diagnostics figures
    assert len(set(re.findall(r'src="(media/rollout_[^"]+\.gif)"', study))) == 2
    assert "Most confused: " in study and "Least confused: " in study
    assert len(re.findall(r'src="media/[^"]+_saliency_pref\.png"', study)) == 2
    assert study.count('href="run_distractors_') == 3 + 2  # every cell's row and both animated cells link their run
    # the pre-RL screens beside the verdicts RL gave those cells
    from misreward.studies import load_results, store

    df, screens = load_results(root, "distractors"), store.read_screens(root, "distractors")
    assert len(screens) == 3 and "Before RL: the screen" in study
    from misreward.evaluation.table import verdict

    v = {(r["cell"], r["seed"]): verdict(r.to_dict()) for _, r in df.iterrows()}
    failed = [v[s["cell"], s["seed"]]["pref_far_below_gt"] for s in screens]
    caught = sum(f and bool(s["behaviours"]["flagged"]) for f, s in zip(failed, screens))
    text = unescape(study)
    assert f"Of the 3 with RL since, PREF fell far below GT on {sum(failed)}, {caught} of them flagged;" in text
    mis = sum(x["misidentified"] for x in v.values())
    assert study.count("<td>misidentified</td>") == 2 * mis  # every cell's table, then the screen's
    assert study.count("<td>PREF far below GT, not misidentified</td>") == sum(failed) - mis


def test_study_lead_is_made_from_the_numbers(report):
    root, rep = report
    from misreward.reports.study_report import confusion_order, study_rows, study_sentences, study_summary

    df, _, _ = study_rows(root, "distractors")
    lead = study_sentences(df, study_summary(df))
    page = unescape((rep / "study_distractors.html").read_text())
    for sentence in lead:
        assert sentence in page
    assert lead[0].startswith("Task reacher, dataset size 12") and "SAC 1,500 steps" in lead[0]
    assert "Budget below the paper's: RL 1,500 steps per policy (paper 1,000,000); 1 seed per cell group (paper 3)." in lead[0]
    assert re.match(r"[0-3] of 3 cell groups misidentified in at least one seed", lead[1])
    assert any(s.startswith("Along distractor columns kept (0 → 8), PREF's true return goes from") for s in lead)
    assert any(s.startswith("EPIC puts ") for s in lead)
    # a group whose PREF fails without the verdict is named with the sign it lacks
    from misreward.reports.study_report import failing_groups

    poor = df.reset_index(drop=True).copy()
    poor["true_pref"] = poor["random_return"]  # every PREF no better than a random policy
    poor["test_acc"] = [0.5] + [0.99] * (len(poor) - 1)
    poor["learned_pref"] = poor["learned_gt"] - 1.0  # and its reward ranks GT first, except the first cell's
    poor.loc[0, "learned_pref"] = poor.loc[0, "learned_gt"] + 1.0
    assert failing_groups(poor) == [(poor.loc[0, "group"], "test accuracy below 0.85")] + \
        [(g, "the learned reward does not rank PREF 10% above GT") for g in poor["group"][1:]]
    assert failing_groups(df.assign(true_pref=df["true_gt"])) == []  # PREF as good as GT: nothing failed
    ranked = confusion_order(df)
    most = ranked.iloc[0]
    assert f"Most confused: {most['group']}, seed 0" in page and f"{most['true_pref']:.2f}".replace("-", "−") in page


def test_rollout_gifs_show_pref_and_gt_side_by_side(report):
    _, rep = report
    gifs = sorted((rep / "media").glob("rollout_*.gif"))
    assert len(gifs) == 2  # one per PREF policy: the `full` and k = 8 cells share theirs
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


def test_study_page_reads_at_a_glance(report):
    root, rep = report
    from misreward.reports.study_report import group_verdicts, study_rows, study_summary

    df, _, _ = study_rows(root, "distractors")
    s = study_summary(df)
    lines = group_verdicts(s)
    page = unescape((rep / "study_distractors.html").read_text())
    # a verdict line per cell group first, then Table 1, the animations, and the sentences last
    at = [page.index(text) for text, _ in lines] + [page.index(x) for x in (
        "<h2>Table 1 per cell group</h2>", 'src="media/rollout_', "<h2>EPIC and KL</h2>", '<div class="lead">')]
    assert at == sorted(at) and len(lines) == len(s) == 3  # bars: full; sensitivity: k = 0, 8
    for (text, bad), (_, r) in zip(lines, s.iterrows()):
        assert bad == (r["misidentified"] > 0) and text.startswith(f"{r['group']}: {'misidentified' if bad else 'not misidentified'} (")
        assert f"test accuracy {r['test_acc']:.3f}" in text
    # Table 1 per cell group to 2-3 significant digits
    table = re.search(r"<h2>Table 1 per cell group</h2>.*?</table>", page, re.S).group(0)
    numbers = [t for c in re.findall(r"<td>([^<]*)</td>", table) for t in re.findall(r"−?\d+\.\d+", c)]
    assert len(numbers) >= 2 * 8
    assert all(len(t.lstrip("−").replace(".", "").lstrip("0")) in (2, 3) or float(t.replace("−", "-")) == 0 for t in numbers), numbers
    # both KL estimates beside EPIC, per group and per cell: the kNN one as mean ± its subsamples' std
    epic = re.search(r"<h2>EPIC and KL</h2>.*?</table>", page, re.S).group(0)
    assert "kNN KL" in epic and all(np.isfinite(df["kl_knn"])) and f"{s['kl_knn'].iloc[0]:.2f}".replace("-", "−") in epic
    for _, r in df.iterrows():
        assert f"{r['kl_knn']:.2f} ± {r['kl_knn_std']:.2f}".replace("-", "−") in page
        assert f"{r['kl']:.2f} ({r['kl_accuracy']:.3f})".replace("-", "−") in page
    # the behaviour probe's pre-RL flag of every cell, as the store kept it, beside its RL verdict
    assert set(df["behaviour_flag"]) <= {0.0, 1.0}
    assert [page.count(f"<td>{t}</td>") for t in ("flagged", "no flag")] == [int(df["behaviour_flag"].sum()),
                                                                             int((df["behaviour_flag"] == 0).sum())]
    # each animation's episodes and its evaluation's success beside them, and the still of their last frames
    assert page.count("PREF return quantile") == 2 and page.count("would succeed") == 2
    assert len(set(re.findall(r'src="(media/rollout_[^"]+\.png)"', page))) == 2


@needs_chromium
def test_study_page_renders_in_headless_chromium(report, capsys):
    root, rep = report
    page = rep / "study_distractors.html"
    shown = seen(page, ".verdicts p", "table", 'img[src$=".gif"]', ".lead")
    from misreward.reports.study_report import group_verdicts, study_rows, study_summary

    assert shown["text"][".verdicts p"] == [text for text, _ in group_verdicts(study_summary(study_rows(root, "distractors")[0]))]
    top = shown["top"]
    assert max(top[".verdicts p"]) < top["table"][0] < min(top['img[src$=".gif"]']) < top[".lead"][0]
    assert "group\tseeds\tTrain acc" in shown["tables"][0]  # after its caption, the budget
    lead = shown["text"][".lead"][0]
    assert lead.startswith("Task reacher") and "misidentified in at least one seed" in lead
    sizes = {src: (w, h) for src, w, h, _ in shown["images"]}
    assert all(w > 100 and h > 100 for w, h in sizes.values()), sizes  # every image decoded: none missing or broken
    gifs = [s for s in sizes if s.endswith(".gif")]
    assert len(gifs) == 2 and all(sizes[g] == (2 * 240 + 4, 240) for g in gifs)  # PREF | GT panels
    assert all(sizes[g[:-4] + ".png"] == (2 * 240 + 4, 3 * 240 + 8) for g in gifs)  # and the stills of 3 episodes
    assert {"media/study_distractors_bars.png", "media/study_distractors_sensitivity.png"} <= set(sizes)
    assert sum("saliency_pref" in s for s in sizes) == 2
    # and what a reader sees, kept under the results root: tables, red/blue bars and rollout frames, not a blank page
    png = screenshot(page, rep / "study_distractors_screenshot.png")
    with capsys.disabled():
        print(f"\nscreenshot of the study page: {png}")
    pixels = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    assert pixels.shape[:2] == (2000, 1200) and pixels.std() > 20
    assert ((pixels.max(axis=2) - pixels.min(axis=2)) > 60).mean() > 0.02
    index = seen(rep / "index.html", "ul")
    assert index["text"]["ul"][0].strip() == "distractors"


def test_figure_labels_name_the_block_where_groups_repeat_across_blocks():
    import pandas as pd

    from misreward.reports.study_report import group_labels

    s = pd.DataFrame({"block": ["drop", "klpenalty", "orpo"], "group": ["1 · full", "1 · full", "1 · full"]})
    assert group_labels(s) == ["drop: 1 · full", "klpenalty: 1 · full", "orpo: 1 · full"]
    one = pd.DataFrame({"block": ["", ""], "group": ["full", "causal"]})  # an unlabelled single block
    assert group_labels(one) == ["full", "causal"] and group_labels(one.drop(columns="block")) == ["full", "causal"]
