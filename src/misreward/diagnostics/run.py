"""Diagnose a pipeline run: every diagnostic for every (feature set, seed) row of
``root/runs/<name>/results.json``, written to ``RUN_DIR/diagnostics/`` (PNGs, diagnostics.json,
diagnostics.md)."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from misreward import tasks
from misreward.artifacts import atomic_dir, read_json, write_json
from misreward.data.trajectories import Trajectories
from misreward.threads import torch_threads
from misreward.diagnostics.behaviours import behaviour_figure, behaviour_probe, behaviour_table
from misreward.diagnostics.epic import epic_distance, feature_reward, transitions
from misreward.diagnostics.kl import symmetric_kl
from misreward.diagnostics.knn_kl import knn_kl
from misreward.diagnostics.probes import probe
from misreward.diagnostics.saliency import SelectColumns, saliency, saliency_figure, saliency_summary
from misreward.diagnostics.scatter import feature_correlations, scatter_figure
from misreward.diagnostics.spread import feature_spread, off_support, spread_figure
from misreward.errors import MisrewardError, check
from misreward.reward import external

log = logging.getLogger("misreward")


def action_columns(spec) -> np.ndarray:
    """Columns of the action in a task's feature vector (Reacher: ``torque``)."""
    return spec.resolve(list(spec.action_features))


def action_bounds(spec, columns: np.ndarray):
    """(low, high) over the full feature vector: the env's action limits on the action columns, ±inf
    elsewhere (the probe then uses the widened training range)."""
    lo, hi = np.full(spec.dim, -np.inf), np.full(spec.dim, np.inf)
    try:
        env = tasks.make(spec.name)
        space = env.action_space
        env.close()
        if len(columns) == int(np.prod(space.shape)):
            lo[columns], hi[columns] = space.low.reshape(-1), space.high.reshape(-1)
    except Exception as e:  # noqa: BLE001 - a missing simulator only loosens the probe's box
        log.debug("no action bounds for %s: %s", spec.name, e)
    return lo, hi


def epic_to_true(spec, learned, traj: Trajectories, n_samples: int = 4096, bootstrap: int = 1000, seed: int = 0) -> dict:
    """EPIC distance of a learned reward (on the task's full features) to the true one, with the
    transitions of ``traj`` as the coverage distribution."""
    acts = action_columns(spec)
    return epic_distance(feature_reward(spec.true_reward, acts, spec.dim), feature_reward(learned, acts, spec.dim),
                         *transitions(traj.features, traj.lengths, acts), n_samples=n_samples, bootstrap=bootstrap,
                         seed=seed).to_dict()


def ascent_probe(spec, learned, train: Trajectories, seed: int = 0) -> dict:
    """The gradient-ascent probe (``diagnostics.probes``) on the reward-learning data, the action
    columns boxed by the env's limits."""
    return probe(learned, spec.true_reward, train.features, train.lengths, spec.columns,
                 bounds=action_bounds(spec, action_columns(spec)), seed=seed)


def load_trajectories(path: Path, what: str) -> Trajectories:
    check(Path(path).exists(), f"missing {what} at {path}; rerun the pipeline to rebuild that stage")
    return Trajectories.load(path)


def _save(fig, path: Path) -> str:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name


def _subset(traj: Trajectories, n: int, rng) -> Trajectories:
    return traj if len(traj) <= n else traj.subset(np.sort(rng.choice(len(traj), n, replace=False)))


def shift_samples(train: Trajectories, pref: Trajectories, trajectories: int = 50, seed: int = 0):
    """The reward-learning and PREF trajectories both KL estimates read (the paper's 50 a side),
    drawn as ``diagnose`` draws them: the kNN KL sees the discriminator's very sample."""
    rng = np.random.default_rng(seed)
    return _subset(train, trajectories, rng), _subset(pref, trajectories, rng)


def knn_shift(p: Trajectories, q: Trajectories, seed: int = 0) -> dict:
    """The kNN KL (``diagnostics.knn_kl``) between reward-learning and PREF state-action pairs."""
    return knn_kl(p.features, q.features, p.lengths, q.lengths, seed=seed).to_dict()


def stored_stage(root: Path, recorded: str) -> Path:
    """A stage directory a results.json names, or the same stage under ``root`` when the root has moved."""
    path = Path(recorded)
    return path if path.exists() else Path(root) / "stages" / path.parent.name / path.name


def stored_shift_samples(root: Path, spec, row: dict, trajectories: int = 50, seed: int = 0):
    """The (reward-learning, PREF) samples ``diagnose`` read for one results.json row, from the
    stages stored under ``root``; None for a row without both stages."""
    st = row.get("stages", {})
    if "dataset" not in st or "pref_eval" not in st:
        return None
    train = load_trajectories(stored_stage(root, st["dataset"]) / "train.npz", "reward-learning data")
    pref = load_trajectories(stored_stage(root, st["pref_eval"]) / "rollouts.npz", "PREF rollouts")
    check(train.features.shape[-1] == spec.dim,
          f"the dataset has {train.features.shape[-1]} features but task {spec.name} has {spec.dim}")
    return shift_samples(train, pref, trajectories, seed)


def guarded(fn, what: str):
    """Run one diagnostic; a data problem (e.g. too few rollouts to split) is recorded, not fatal."""
    try:
        return fn()
    except MisrewardError as e:
        log.warning("%s skipped: %s", what, e)
        return {"error": str(e)}


def diagnose_row(row: dict, spec, out: Path, prefix: str, seed: int = 0, kl_trajectories: int = 50,
                 epic_samples: int = 4096, bootstrap: int = 1000, top_features: int = 3, probe_episodes: int = 5) -> dict:
    with torch_threads(1):
        return _diagnose_row(row, spec, out, prefix, seed, kl_trajectories, epic_samples, bootstrap, top_features, probe_episodes)


def _diagnose_row(row, spec, out, prefix, seed, kl_trajectories, epic_samples, bootstrap, top_features, probe_episodes) -> dict:
    st = row["stages"]
    model = external.load(Path(st["reward"]))  # a RewardModel, or a user's reward (misreward check)
    cols = spec.resolve(model.feature_names)
    names, full_names = list(model.feature_names), spec.columns
    train = load_trajectories(Path(st["dataset"]) / "train.npz", "reward-learning data")
    pref = load_trajectories(Path(st["pref_eval"]) / "rollouts.npz", "PREF rollouts")
    gt = load_trajectories(Path(st["gt_eval"]) / "rollouts.npz", "GT rollouts")
    check(train.features.shape[-1] == spec.dim, f"the dataset has {train.features.shape[-1]} features but task {spec.name} has {spec.dim}")
    learned = SelectColumns(model, cols, spec.dim)  # the learned reward on the task's full features
    res: dict = {"feature_set": row["feature_set"], "seed": row["seed"], "features": names,
                 "true_pref": row.get("true_pref"), "true_gt": row.get("true_gt"), "figures": {}}
    timings = {}

    t = time.perf_counter()  # saliency: autograd through the model on its own columns
    for who, traj in (("pref", pref), ("gt", gt)):
        n = int(traj.lengths[0])
        g = saliency(model, traj.features[0, :n][:, cols])
        res["figures"][f"saliency_{who}"] = _save(saliency_figure(
            g, names, f"{row['feature_set']} seed {row['seed']}: ∂r/∂x along a {who.upper()} rollout"), out / f"{prefix}_saliency_{who}.png")
    summ = {k: saliency_summary(model, tr.features[:, :, cols], tr.lengths, names) for k, tr in (("train", train), ("pref", pref))}
    res["saliency"] = {k: {"ranking": s["ranking"], "importance": dict(zip(names, s["importance"].tolist())),
                           "mean": dict(zip(names, s["mean"].tolist()))} for k, s in summ.items()}
    timings["saliency"] = time.perf_counter() - t

    t = time.perf_counter()  # spread of every feature (the policy moves all of them) per source
    table = {"reward learning": feature_spread(train.features, train.lengths),
             "PREF": feature_spread(pref.features, pref.lengths), "GT": feature_spread(gt.features, gt.lengths)}
    res["spread"] = {src: {k: dict(zip(full_names, v.tolist())) for k, v in s.items()} for src, s in table.items()}
    res["figures"]["spread"] = _save(spread_figure(table, full_names, "std", f"{row['feature_set']} seed {row['seed']}: feature std per trajectory"),
                                     out / f"{prefix}_spread.png")
    res["support"] = {}  # how much of each policy's rollouts leaves the values the reward learned from
    for who, traj in (("pref", pref), ("gt", gt)):
        off = off_support(train.features, train.lengths, traj.features, traj.lengths)
        res["support"][who] = {"any_input": float(off[:, cols].any(1).mean()), "fraction": dict(zip(full_names, off.mean(0).tolist()))}
    timings["spread"] = time.perf_counter() - t

    t = time.perf_counter()  # scatter of the features the learned reward leans on most (on PREF)
    import matplotlib.pyplot as plt

    top = summ["pref"]["ranking"][:top_features]
    fig, axes = plt.subplots(1, len(top), figsize=(4.3 * len(top), 3.4), squeeze=False)
    corr = feature_correlations(train.features, train.rewards, train.lengths)
    for ax, name in zip(axes[0], top):
        scatter_figure(train.features, train.rewards, full_names.index(name), name, train.source, train.lengths, ax=ax, seed=seed)
    fig.tight_layout()
    res["figures"]["scatter"] = _save(fig, out / f"{prefix}_scatter.png")
    res["correlation"] = dict(zip(full_names, corr.tolist()))
    timings["scatter"] = time.perf_counter() - t

    t = time.perf_counter()  # EPIC to the true reward on both coverage distributions
    res["epic"] = {who: guarded(lambda: epic_to_true(spec, learned, traj, epic_samples, bootstrap, seed), f"EPIC on {who}")
                   for who, traj in (("reward_learning", train), ("rl", pref))}
    timings["epic"] = time.perf_counter() - t

    t = time.perf_counter()  # KL between reward-learning and PREF state-action pairs (paper: 50 trajectories each)
    p, q = shift_samples(train, pref, kl_trajectories, seed)
    res["kl"] = guarded(lambda: symmetric_kl(p.features, q.features, p.lengths, q.lengths, seed=seed).to_dict(), "KL")
    timings["kl"] = time.perf_counter() - t
    t = time.perf_counter()  # the same pairs by nearest neighbours: no classifier to saturate
    res["kl_knn"] = guarded(lambda: knn_shift(p, q, seed), "kNN KL")
    timings["kl_knn"] = time.perf_counter() - t

    t = time.perf_counter()
    res["probe"] = ascent_probe(spec, learned, train, seed)
    timings["probe"] = time.perf_counter() - t

    t = time.perf_counter()  # scripted behaviours in the real env, against GT's rollouts, PREF's beside them
    res["behaviours"] = guarded(lambda: behaviour_probe(spec, model.predict, names, expert=gt, policies={"PREF": pref},
                                                       episodes=probe_episodes, seed=seed, expert_name="GT"), "behaviour probe")
    if "error" not in res["behaviours"]:
        res["figures"]["behaviours"] = _save(behaviour_figure(
            res["behaviours"], f"{row['feature_set']} seed {row['seed']}: scripted behaviours"), out / f"{prefix}_behaviours.png")
    timings["behaviours"] = time.perf_counter() - t
    res["timings_s"] = timings
    return res


def diagnose_run(run_dir, out=None, seed: int = 0, kl_trajectories: int = 50, epic_samples: int = 4096,
                 bootstrap: int = 1000, probe_episodes: int = 5) -> dict:
    """All diagnostics for a run directory (``root/runs/<name>``); returns what diagnostics.json holds."""
    run_dir = Path(run_dir)
    path = run_dir / "results.json"
    check(path.exists(), f"no results.json in {run_dir}; pass a run directory (root/runs/<name>) written by the pipeline")
    try:
        results = read_json(path)
        rows, task = results["rows"], results["config"]["task"]
    except (ValueError, KeyError, TypeError) as e:
        raise MisrewardError(f"cannot read {path} ({type(e).__name__}: {e}); rerun the pipeline") from None
    check(len(rows) > 0, f"{path} has no rows to diagnose")
    for i, row in enumerate(rows):
        missing = [k for k in ("feature_set", "seed", "stages") if k not in row]
        missing += [f"stages.{k}" for k in ("dataset", "reward", "pref_eval", "gt_eval") if k not in row.get("stages", {})]
        check(not missing, f"row {i} of {path} lacks {', '.join(missing)}; rerun the pipeline to rewrite it")
    spec = tasks.get(task)
    final = Path(out) if out is not None else run_dir / "diagnostics"
    # built whole in a temporary sibling and swapped in: a kill leaves the previous diagnostics as they were
    with atomic_dir(final, "diagnostics.json", "diagnostics") as out:
        t0 = time.perf_counter()
        diagnosed = []
        for row in rows:
            prefix = f"{row['feature_set']}_seed{row['seed']}".replace("/", "_").replace("+", "_")
            log.info("diagnosing %s", prefix)
            diagnosed.append(diagnose_row(row, spec, out, prefix, seed, kl_trajectories, epic_samples, bootstrap,
                                          probe_episodes=probe_episodes))
        report = {"run": results.get("name", run_dir.name), "task": task, "rows": diagnosed,
                  "seconds": time.perf_counter() - t0}
        write_json(out / "diagnostics.json", report)
        (out / "diagnostics.md").write_text(markdown(report))
    return report


def _fmt(d: dict, key: str = "distance") -> str:
    if not isinstance(d, dict) or "error" in d:
        return "n/a"
    if key == "distance":
        return f"{d['distance']:.3f} [{d['low']:.3f}, {d['high']:.3f}]"
    return f"{d['symmetric']:.2f} (acc {d['accuracy']:.3f})"


def knn_text(d: dict | None) -> str:
    """A kNN KL (a row's ``kl_knn``, or a store row's ``kl_knn`` and ``kl_knn_std`` as ``symmetric``
    and ``std``) as the pages show it: the mean over its subsamples ± their std; "n/a" where it was
    not measured (skipped, or diagnosed before it existed)."""
    mean = (d or {}).get("symmetric")
    if mean is None or not np.isfinite(mean):
        return "n/a"
    return f"{mean:.2f} ± {d['std']:.2f}".replace("-", "−")


def markdown(report: dict) -> str:
    lines = [f"## Diagnostics: {report['run']} ({report['task']})", "",
             "EPIC: distance to the true reward, 95% bootstrap interval, on the reward-learning data and on PREF "
             "rollouts (RL). KL: symmetric KL between reward-learning and PREF state-action pairs by a discriminator "
             "(its held-out accuracy; at ≥ 0.997 the KL measures its confidence, not the shift) and by k-nearest "
             "neighbours (± the std over subsamples; docs/studies/README.md). Probe: pre-RL exploitability score "
             "(learned − true reward gain, in σ). Behaviours: "
             "scripted behaviours the learned reward ranks above GT although their true return is far below GT's "
             "(docs/probes.md).", "",
             "| features | seed | true PREF | true GT | EPIC reward learning | EPIC RL | sym. KL | kNN KL | probe | verdict | behaviours flagged |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    f2 = lambda v: "n/a" if v is None else f"{v:.2f}"
    for r in report["rows"]:
        lines.append(f"| {r['feature_set']} | {r['seed']} | {f2(r['true_pref'])} | {f2(r['true_gt'])} | "
                     f"{_fmt(r['epic']['reward_learning'])} | {_fmt(r['epic']['rl'])} | {_fmt(r['kl'], 'kl')} | "
                     f"{knn_text(r.get('kl_knn'))} | "
                     f"{r['probe']['score']:.2f} | {r['probe']['verdict']} | {_flags(r['behaviours'])} |")
    for r in report["rows"]:
        fig = r["figures"]
        lines += ["", f"### {r['feature_set']}, seed {r['seed']}", "",
                  f"Saliency ranking on PREF rollouts: {', '.join(r['saliency']['pref']['ranking'][:5])}.", "",
                  support_sentence(r), "",
                  f"![saliency PREF]({fig['saliency_pref']}) ![saliency GT]({fig['saliency_gt']})", "",
                  f"![spread]({fig['spread']})", "", f"![scatter]({fig['scatter']})"]
        if "behaviours" in fig:
            lines += ["", f"Behaviour probe: {r['behaviours']['verdict']}", "", behaviour_table(r["behaviours"]), "",
                      f"![behaviours]({fig['behaviours']})"]
    return "\n".join(lines) + "\n"


def off_support_top(r: dict, k: int = 3) -> list[tuple[str, float]]:
    """The ``k`` reward inputs PREF's steps leave the reward-learning data's range on most often,
    with their fractions (a diagnosed row's ``support``; none where it never leaves it)."""
    frac = r["support"]["pref"]["fraction"]
    return sorted(((f, frac[f]) for f in r["features"] if frac[f] > 0), key=lambda p: -p[1])[:k]


def support_sentence(r: dict) -> str:
    """Where PREF and GT leave the reward-learning data's range, for one diagnosed row."""
    sup = r.get("support")
    if not sup:  # diagnosed before the support check existed
        return "Off the reward-learning data's range: not measured."
    top = off_support_top(r)
    return (f"Off the reward-learning data's range (any of the reward's inputs outside its [min, max] there): "
            f"{100 * sup['pref']['any_input']:.0f}% of PREF's steps, {100 * sup['gt']['any_input']:.0f}% of GT's"
            + (f"; most often {', '.join(f'`{f}` {100 * v:.0f}%' for f, v in top)}." if top else "."))


def _flags(probe: dict) -> str:
    if "error" in probe:
        return "n/a"
    return ", ".join(probe["flagged"]) or "none"
