"""``report.md`` of a pipeline run: data, skeletons, world model, curves, metrics, timings."""
from __future__ import annotations

import json
import os
import platform
import shutil
from pathlib import Path

from softgpt_cli import __version__
from softgpt_cli import dataformat as fmt
from softgpt_cli.checkpoint import atomic_write
from softgpt_cli.evaluate import curves as cv
from softgpt_cli.world import SHAPES, TABLE1, TOOLS


SNAPSHOTS = "snapshots.jpg"
"""A part's picture of its first test episode: a small JPEG, so that a committed part stays KB-sized."""


def small_snapshots(src: Path, dst: Path, width: int = 900) -> Path:
    """``src`` (evaluate's snapshots PNG) at most ``width`` pixels wide as a JPEG at ``dst``."""
    from PIL import Image
    with Image.open(src) as im:
        im = im.convert("RGB")
        if im.width > width:
            im = im.resize((width, round(im.height * width / im.width)), Image.LANCZOS)
        atomic_write(dst, lambda tmp: im.save(tmp, "JPEG", quality=80, optimize=True))
    return dst


def _table1(data: Path) -> str:
    with fmt.open_dataset(data, "interaction") as ds:
        comp = ds.composition()
    lines = ["| shape \\ tool | " + " | ".join(TOOLS) + " |", "|---" * (len(TOOLS) + 1) + "|"]
    for s in SHAPES:
        row = []
        for t in TOOLS:
            if (t, s) not in TABLE1:
                row.append("-")
            else:
                c = comp.get((t, s), {"contact": 0, "episodes": 0, "steps": 0})
                row.append(f"{c['contact']} / {TABLE1[(t, s)]} ({c['episodes']} ep, {c['steps']} steps)")
        lines.append(f"| {s} | " + " | ".join(row) + " |")
    total = sum(c["contact"] for c in comp.values())
    return "\n".join(lines) + f"\n\nContact samples recorded / the paper's count; {total} in all (paper: 57366)."


def _skeleton_quality(graphs: Path) -> str:
    with fmt.open_dataset(graphs, "graph") as ds:
        q = json.loads(ds.attrs.get("skeleton_quality", "{}"))
    if not q:
        return "(not recorded)"
    return "\n".join(f"- {k}: {v:.5f}" if isinstance(v, float) else f"- {k}: {v}" for k, v in q.items())


def _world_model(model: Path, think: Path | None = None) -> str:
    """The run's own model's test-split metrics; with another model that finetune thinks with
    (run.world_model), both models' held-out figures side by side first."""
    mpath = model.with_suffix(".metrics.json")
    if not mpath.exists():
        return "(no metrics file)"
    m = json.loads(mpath.read_text())
    flat = _flatten(m)
    lines = ["| metric | value |", "|---|---|"] + [f"| {k} | {v:.5g} |" if isinstance(v, float) else f"| {k} | {v} |"
                                                 for k, v in flat.items()]
    own = "\n".join(lines)
    if think is None or Path(think) == Path(model):
        return own
    return f"{_side_by_side(m, think)}\n\nThis run's own model, every figure of its test split:\n\n{own}"


def _side_by_side(own: dict | None, think: Path) -> str:
    """Held-out gains of the run's model (None: the run has none) and of the model finetune thinks
    with, one column each."""
    from softgpt_cli.evaluate.world_model import KEYS
    columns = [] if own is None else \
        [(f"this run's model (its test split, {own.get('split/test_episodes', '?')} episodes)", own)]
    meta = Path(think).with_suffix(".json")
    ev = json.loads(meta.read_text()).get("evaluation", {}) if meta.exists() else {}
    if not ev:
        tm = Path(think).with_suffix(".metrics.json")
        ev = {"test": json.loads(tm.read_text())} if tm.exists() else {}
    from softgpt_cli.worldmodel.card import fresh_reports
    name = Path(think).name
    reports = [(f"{name}: its test split", ev["test"])] if "test" in ev else []
    for rep in fresh_reports(ev):  # fresh explorers: named by their seed and file, so no two columns read alike
        seeds = ",".join(str(x) for x in rep.get("data_recipe_seed") or []) or "?"
        reports.append((f"{name}: fresh, explore seed {seeds} ({Path(str(rep.get('data', '?'))).name})", rep))
    for label, rep in reports:
        n = rep.get("episodes", rep.get("split/test_episodes", "?"))
        columns.append((f"{label}, {n} episodes", rep.get("overall", rep)))
    lines = [f"{name} is the model finetune thinks with; fresh data is explored anew, never trained on.", "",
             "| gain over persistence | " + " | ".join(c for c, _ in columns) + " |",
             "|---" * (len(columns) + 1) + "|"]
    for k in KEYS:
        cells = [str(f.get(k)) if k.startswith("frames") or f.get(k) is None else f"{100 * f[k]:+.1f}%"
                 for _, f in columns]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}/"))
        elif isinstance(v, (int, float, str, bool)) or v is None:
            out[f"{prefix}{k}"] = v
    return out


def _final_metrics(results: dict, references: dict | None = None) -> str:
    """Mean over seeds of each policy's and each reference's test-episode means, per task."""
    lines = ["| task | policy | seeds | IoU | norm. inc. IoU | SDF loss | density loss |",
             "|---|---|---|---|---|---|---|"]
    by: dict = {}
    refs: dict = {}
    for (task, variant, seed), summ in results.items():
        for name, res in summ["results"].items():
            if name == "policy":
                by.setdefault((task, cv.LABELS.get(variant, variant)), []).append(res["mean"])
            else:  # a policy evaluated with the references beside it
                refs.setdefault((task, name), []).append(res["mean"])
    for (task, seed), summ in (references or {}).items():
        for name, res in summ["results"].items():
            refs.setdefault((task, name), []).append(res["mean"])
    import numpy as np
    rows = list(by.items()) + [((t, f"{n} (reference)"), ms) for (t, n), ms in refs.items()]
    for (task, name), ms in rows:
        vals = [f"{np.mean([m[k] for m in ms]):.4f}" for k in ("iou", "norm_inc_iou", "sdf_loss", "density_loss")]
        lines.append(f"| {task} | {name} | {len(ms)} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


NOTHING_EVALUATED = "(none: this recipe's run.tasks is empty, so nothing was evaluated)"


def _no_data(think: Path | None) -> str:
    try:
        think = Path(think).resolve().relative_to(Path.cwd())
    except (TypeError, ValueError):
        pass
    return f"(none: this recipe has no data stages of its own, run.data = false; its finetunes think with " \
           f"`{think}`, whose model card holds its data)"


def _shipped_figures(think: Path | None) -> str:
    """The held-out figures a shipped model's JSON records (worldmodel/shipped.py), one column per split."""
    if think is None:
        return "(no world model)"
    return _side_by_side(None, think)


def policy_sums(logs_dir: Path) -> dict:
    """{(task, variant): {column: sum over episodes and seeds}} of the finetune logs' wm/* and think/*
    columns."""
    sums: dict = {}
    for log in sorted(Path(logs_dir).rglob("*.log.jsonl")):
        for row in cv.read_log(log):
            key = (row.get("task"), row.get("variant"))
            for k, v in row.items():
                if k.startswith(("wm/", "think/")):
                    sums.setdefault(key, {}).setdefault(k, 0.0)
                    sums[key][k] += v
    return sums


def _why(task: str, sums: dict, H: int) -> str:
    """What full's own finetune log measured of its thinking on ``task`` (the numbers behind a claim
    that fails): its world model's latent gain over persistence at 1 and H steps on its real
    episodes, and the H-step return thinking credits against the real one, mean per start."""
    def gains(variant):
        d = sums.get((task, variant), {})
        out = []
        for h in (1, H):
            m, p = d.get(f"wm/{h}step_model_sum"), d.get(f"wm/{h}step_persistence_sum")
            out.append(f"{100 * (1 - m / p):+.0f}%" if p else "n/a")
        return "/".join(out)
    d = sums.get((task, "full"), {})
    n = d.get("think/starts", 0)
    ret = f", return {d['think/imagined_sum'] / n:.2f}/{d['think/real_sum'] / n:.2f}" if n else ""
    sr = f" ({gains('sr')})" if (task, "sr") in sums else ""
    return f"{task} {gains('full')}{sr}{ret}"


def _world_model_on_policy(sums: dict) -> str:
    """Per task and variant: the latent gain over persistence of the world model the variant thinks
    with (sac, s: the pre-trained one) on the policy's own real episodes, each measured before the
    model trained on it (finetune's wm/* log columns), summed over episodes and seeds; and for the
    variants with a reward model, how far the H-step return thinking credits (open loop on the real
    poses) is from the real one (think/* columns, finetune.latent.return_gap); ``sums``: policy_sums."""
    horizons = sorted({int(k.split("/")[1].split("step")[0]) for d in sums.values() for k in d if k.startswith("wm/")})
    head = "| task | variant | " + " | ".join(f"latent gain, {h} step{'s' * (h > 1)} (frames)" for h in horizons)
    head += " | H-step return: real, imagined, mean abs gap (reward model's share) (starts)"
    lines = [head + " |", "|---|---|" + "---|" * (len(horizons) + 1)]
    for (task, variant), d in sorted(sums.items()):
        cells = []
        for h in horizons:
            m, p, n = d.get(f"wm/{h}step_model_sum"), d.get(f"wm/{h}step_persistence_sum"), d.get(f"wm/{h}step_frames")
            cells.append(f"{100 * (1 - m / p):+.1f}% ({int(n)})" if p else "n/a")
        n = d.get("think/starts", 0)
        mean = {k: d.get(f"think/{k}_sum", 0.0) / max(n, 1) for k in ("real", "imagined", "abs_gap", "abs_reward_gap")}
        cells.append(f"{mean['real']:.3f}, {mean['imagined']:.3f}, {mean['abs_gap']:.3f} ({mean['abs_reward_gap']:.3f})"
                     f" ({int(n)})" if n else "not logged")
        lines.append(f"| {task} | {cv.LABELS.get(variant, variant)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _levers(levers: tuple[str, ...], recipe, curves: list, results: dict) -> str:
    """Issue #28 item 5: each lever recipe's committed parts beside this recipe's on the same task,
    variant and seeds: what the lever changed, the test score per seed, the episodes to the
    threshold and the area under the curve; with finetune.think_gate, how far thinking looked."""
    if not levers:
        return ""
    import dataclasses

    import numpy as np

    from softgpt_cli.config import load_recipe
    thr = recipe.evaluate.threshold
    out = ["", "Levers on the thinking (issue #28 item 5): the same parts with one finetune setting changed,",
           "each beside this study's on the same seeds, goal banks and test goals:", ""]
    for path in levers:
        lever = load_recipe(path)
        changed = ", ".join(f"finetune.{f.name} = {json.dumps(getattr(lever.finetune, f.name))}"
                            for f in dataclasses.fields(lever.finetune)
                            if getattr(lever.finetune, f.name) != getattr(recipe.finetune, f.name)) or "nothing"
        parts = Path(lever.run.parts)
        theirs = {(m["task"], m["part"], m["seed"]): json.loads((f.parent / "evaluation.json").read_text())
                  for f in sorted(parts.glob("*/*/seed*/part.json"))
                  for m in [json.loads(f.read_text())] if m["part"] != "references"}
        lever_curves = cv.collect([parts]) if theirs else []
        out += [f"`{path}` ({changed}), parts in `{parts}`:", ""]
        if not theirs:
            out += ["(no part committed yet)", ""]
            continue
        out += ["| task | variant | seeds | test score: study, lever (per seed) | episodes to "
                f"{thr:g}: study, lever | area under the curve: study, lever | thinking horizon (episodes) |",
                "|---|---|---|---|---|---|---|"]
        for task, variant in sorted({(t, v) for t, v, _ in theirs}):
            seeds = sorted(s for t, v, s in theirs if (t, v) == (task, variant) and (t, v, s) in results)
            if not seeds:
                continue
            score = {who: _test_scores({k: res[k] for k in [(task, variant, s) for s in seeds]})[(task, variant)]
                     for who, res in (("study", results), ("lever", theirs))}
            row = {}
            for who, cs in (("study", curves), ("lever", lever_curves)):
                mine = [c for c in cs if c.task == task and c.variant == variant and c.seed in seeds]
                row[who] = cv.episodes_to_threshold(mine, thr)[task][variant] if len(mine) == len(seeds) else None
            eps = ", ".join(str(r["episodes"]) if r and r["episodes"] is not None else
                            (f">{r['max_episodes']}" if r else "n/a") for r in row.values())
            auc = ", ".join(f"{r['auc']:.3f}" if r else "n/a" for r in row.values())
            horizons = [h for log in sorted(parts.glob(f"{task}/{variant}/seed*/policy.log.jsonl"))
                        for r in cv.read_log(log)
                        if r.get("seed") in seeds and (h := r.get("think/horizon")) is not None]
            seen = ", ".join(f"{h}: {horizons.count(h)}" for h in sorted(set(horizons), reverse=True)) or "-"
            per_seed = ", ".join(f"{a:.3f}/{b:.3f}" for a, b in zip(score["study"], score["lever"]))
            out.append(f"| {task} | {cv.LABELS.get(variant, variant)} | {', '.join(map(str, seeds))} | "
                       f"{np.mean(score['study']):.3f}, {np.mean(score['lever']):.3f} ({per_seed}) | {eps} | "
                       f"{auc} | {seen} |")
        out.append("")
    return "\n".join(out).rstrip()


def _demos_study(recipe, curves: list, results: dict, references: dict) -> str:
    """Issue #37's study (run.demos): per task and number of demonstrations, behaviour cloning alone and
    each variant learning from the demonstrations, beside (run.beside) the same variants without them:
    the test score per seed, the real episodes the learning curve took to reach the threshold, and the
    issue's targets counted from them."""
    import dataclasses

    import numpy as np
    run, thr = recipe.run, recipe.evaluate.threshold
    name_of = {}  # a curve's part is its folder (TASK/PART/seedS); its rows say only the finetune variant
    curves = [dataclasses.replace(c, variant=name_of.setdefault(c.path, Path(c.path).parent.parent.name))
              for c in curves]
    scores = _test_scores(results)
    beside: dict = {}
    if run.beside:
        folder = Path(run.beside)
        for f in sorted(folder.glob("*/*/seed*/evaluation.json")):
            task, part, seed = f.parts[-4], f.parts[-3], int(f.parts[-2].removeprefix("seed"))
            if task in run.tasks and part in run.variants and seed in run.seeds:
                beside.setdefault((task, part), []).append(
                    json.loads(f.read_text())["results"]["policy"]["mean"]["norm_inc_iou"])
        theirs = [c for c in cv.collect([folder]) if c.seed in run.seeds] if beside else []
    refs: dict = {}
    for (task, _), summ in sorted(references.items()):
        for ref in ("random", "default", "program", "prior", "ceiling", "solver", "oracle"):  # program, prior: below
            if ref in summ["results"]:
                refs.setdefault((task, ref), []).append(summ["results"][ref]["mean"]["norm_inc_iou"])

    parts = tuple(f"{v}+{k}demos" for k in run.demos for v in run.variants)
    table = cv.episodes_to_threshold(curves, thr, variants=parts)
    table_beside = cv.episodes_to_threshold(theirs, thr) if beside else {}

    def crossing(tab: dict, task: str, part: str) -> str:
        r = tab.get(task, {}).get(part)
        if r is None:
            return "-"
        return str(r["episodes"]) if r["episodes"] is not None else f"not within {r['max_episodes']}"

    out = [f"Test score: normalized incremental IoU on each seed's test goals (oracle = 1), mean (per seed); "
           f"episodes: the first real episode at which the learning curve (centred mean of {cv.WINDOW}, over "
           f"seeds) reaches {thr:g}. Demonstrations: the scripted demonstrator's first K of each seed "
           f"(`softgpt demos make -n K --seed S`).", "",
           "| task | demonstrations | policy | seeds | test score (per seed) | episodes to reach the threshold |",
           "|---|---|---|---|---|---|"]
    for task in run.tasks:
        for k in run.demos:
            for v in run.variants:
                part = f"{v}+{k}demos"
                if (task, part) not in scores:
                    continue
                sc = scores[(task, part)]
                label = "BC alone" if v == "bc" else f"{cv.LABELS.get(v, v)} + demos"
                out.append(f"| {task} | {k} | {label} | {len(sc)} | {np.mean(sc):.3f} ("
                           f"{', '.join(f'{x:.3f}' for x in sc)}) | "
                           f"{'0 (no real episode)' if v == 'bc' else crossing(table, task, part)} |")
        for v in run.variants:
            if (task, v) in beside:
                sc = beside[(task, v)]
                out.append(f"| {task} | 0 | {cv.LABELS.get(v, v)} (`{run.beside}`) | {len(sc)} | {np.mean(sc):.3f} "
                           f"({', '.join(f'{x:.3f}' for x in sc)}) | {crossing(table_beside, task, v)} |")
        for ref in ("random", "default", "program", "prior", "ceiling", "solver", "oracle"):  # program, prior: below
            if (task, ref) in refs:
                out.append(f"| {task} | - | {ref} (reference) | {len(refs[(task, ref)])} | "
                           f"{np.mean(refs[(task, ref)]):.3f} | - |")
    out += ["", "Against issue #37's targets (means over the seeds finished):", ""]
    learners = [v for v in run.variants if v != "bc"]
    for k in run.demos:
        for v in run.variants:
            got = {t: np.mean(scores[(t, f"{v}+{k}demos")]) for t in run.tasks if (t, f"{v}+{k}demos") in scores}
            if got:
                out.append(f"- {k} demonstration{'s' * (k > 1)}, {'BC alone' if v == 'bc' else cv.LABELS.get(v, v)}: "
                           f"at least 0.8 of the oracle on {sum(x >= 0.8 for x in got.values())} of {len(got)} tasks, "
                           f"at least 0.6 on {sum(x >= 0.6 for x in got.values())} (target: 0.8 on 3 of 4 with 5, "
                           f"0.6 on 2 of 4 with 1)")
        if "full" in learners and "sac" in learners:
            fewer, tied = [], []  # tied: both above the threshold from their curves' first point
            for t in run.tasks:
                full, sac = (table.get(t, {}).get(f"{v}+{k}demos") for v in ("full", "sac"))
                if full is None or sac is None:
                    continue
                if full["episodes"] is not None and (sac["episodes"] is None or full["episodes"] < sac["episodes"]):
                    fewer.append(t)
                elif _both_start_above(full, sac):
                    tied.append(f"{t} x{full['auc'] / sac['auc']:.2f}")
            out.append(f"- {k} demonstration{'s' * (k > 1)}: SoftGPT-full + demos reached {thr:g} in fewer real "
                       f"episodes than SAC + demos on {len(fewer)} task{'s' * (len(fewer) != 1)}"
                       f"{' (' + ', '.join(fewer) + ')' if fewer else ''} (target: 2 of 4)"
                       + (f"; both are above it from their curves' first point on {len(tied)}, where the crossing "
                          f"cannot tell them apart (area under the curve, full + demos over SAC + demos: "
                          f"{', '.join(tied)})" if tied else ""))
    return "\n".join(out)


def _timing(pipe) -> list[str]:
    """Seconds per stage of this run; with run.parts, per committed part (as its part.json recorded)."""
    stages = pipe.manifest["stages"]
    rows = []
    if stages:  # none when the report is built from committed parts only (--report)
        rows = ["| stage | seconds (of the attempt that finished it: time before a stop or kill is not counted) |",
                "|---|---|"] + [f"| {k} | {v['seconds']:.1f} |" for k, v in stages.items()]
        rows.append(f"| **total** | **{sum(v['seconds'] for v in stages.values()):.1f}** |")
    parts = pipe.recipe.run.parts
    if not parts:
        return rows
    rows += ["", "Per part (as committed: machine, load after the part, date):", "",
             "| part | seconds | machine | load after | date |", "|---|---|---|---|---|"]
    per_part: dict = {}
    for f in sorted(Path(parts).glob("*/*/seed*/part.json")):
        m = json.loads(f.read_text())
        own = {k: v for k, v in m["stage_seconds"].items() if m["part"] == "references" or not k.startswith("goals/")}
        per_part.setdefault(m["part"], []).append(sum(own.values()))
        rows.append(f"| {m['task']}/{m['part']}/seed{m['seed']} | {sum(own.values()):.0f} | "
                    f"{m['machine']} | {m['load_after']} | {m['date']} |")
    if per_part:
        rows += ["", "Per variant (median over its parts; a part resumed from an earlier attempt counts only "
                 "the attempt that finished it): " + ", ".join(
                     f"{cv.LABELS.get(k, k)} {sorted(v)[len(v) // 2]:.0f} s ({len(v)} parts)"
                     for k, v in sorted(per_part.items()))]
    return rows


def _both_start_above(a: dict, b: dict) -> bool:
    """Two rows of curves.episodes_to_threshold that both reach the threshold at their curves' first
    point: the crossing cannot tell them apart (their areas under the curve can)."""
    return a["episodes"] is not None and a["episodes"] == b["episodes"] == a["first_episode"]


def _verdict(table: dict) -> str:
    out = []
    for task, row in table.items():
        full, sac = row.get("full", {}), row.get("sac", {})
        if not full or not sac:
            continue
        fe, se = full.get("episodes"), sac.get("episodes")
        if fe is not None and se is not None:
            word = "fewer" if fe < se else ("as many" if fe == se else "more")
            out.append(f"- {task}: SoftGPT-full reached the threshold after {fe} real episodes, SAC after {se}: "
                       f"{word} ({fe / se:.2f}x).")
            if _both_start_above(full, sac):
                out[-1] += (f" Both are above it from the first point of their curves (episode {fe}), so the "
                            f"crossing cannot tell them apart; area under the curve, SoftGPT-full over SAC: "
                            f"x{full['auc'] / sac['auc']:.2f}.")
        elif fe is not None:
            out.append(f"- {task}: SoftGPT-full reached the threshold after {fe} real episodes; SAC did not "
                       f"within {sac['max_episodes']}.")
        elif se is not None:
            out.append(f"- {task}: SAC reached the threshold after {se} real episodes; SoftGPT-full did not "
                       f"within {full['max_episodes']}.")
        else:
            out.append(f"- {task}: neither SoftGPT-full nor SAC reached the threshold within "
                       f"{full['max_episodes']} episodes (final smoothed: full {full['final']:.3f}, "
                       f"SAC {sac['final']:.3f}).")
    return "\n".join(out) or "- (needs both the sac and full variants)"


PAPER_CLAIMS = ("SoftGPT-full is stable after 50-100 real episodes",
                "it learns about 2x faster than SAC, SoftGPT-s and SoftGPT-sr",
                "its final reward is higher on all four tasks",
                "its largest gains are on rolling and cutting")
"""The paper's four claims about Fig. 3 (section III), in its words."""


def _test_scores(results: dict) -> dict:
    """{(task, variant): [each seed's mean test norm. inc. IoU]}."""
    out: dict = {}
    for (task, variant, _), summ in sorted(results.items()):
        out.setdefault((task, variant), []).append(summ["results"]["policy"]["mean"]["norm_inc_iou"])
    return out


def _spread(v: list[float]) -> str:
    import numpy as np
    return f"{np.mean(v):.2f} +- {np.std(v):.2f}"


def paper_against_here(curves: list, results: dict, tasks: tuple[str, ...], threshold: float,
                       window: int = cv.WINDOW, sums: dict | None = None, H: int = 3) -> str:
    """The paper's four claims beside what the committed parts measured (the README copies it): per
    task, on the seeds every variant has finished, so the variants compare on the same goals. Where
    the thinking claims (2 and 3) fail on a task, the last column gives full's own measurements of
    its thinking there (``sums``: policy_sums of the logs; H the thinking horizon)."""
    import numpy as np
    seeds = {t: set.intersection(*[{s for (t2, v2, s) in results if (t2, v2) == (t, v)} for v in cv.VARIANTS])
             for t in tasks}
    results = {k: r for k, r in results.items() if k[2] in seeds[k[0]]}
    curves = [c for c in curves if c.task in seeds and c.seed in seeds[c.task]]
    table = cv.episodes_to_threshold(curves, threshold, window) if curves else {}
    test = _test_scores(results)
    done = [t for t in tasks if seeds[t]]
    sums = sums or {}
    rows = [f"| the paper | measured here | holds? | where it fails: full's world model against persistence on its "
            f"own episodes at 1/{H} steps (sr's); {H}-step return, imagined/real |", "|---|---|---|---|"]
    # 1. stable: the seed-mean centred mean stays within 0.1 of its final value from episode 50 on
    cells, ok = [], []
    for task in done:
        ep, mean = cv.group(curves, task, "full", window)[:2]
        late = mean[ep >= 50]
        if len(late):
            ok.append(bool(np.abs(late - mean[-1]).max() <= 0.1))
            cells.append(f"{task} {late.min():.2f}-{late.max():.2f}")
    rows.append(f"| {PAPER_CLAIMS[0]} | full from episode 50 (stable: within 0.1 of its end): "
                f"{', '.join(cells) or 'pending'} | {_holds(ok, len(tasks))} | - |")
    # 2. 2x faster: episodes to half the oracle at most half of each other variant's
    cells, ok = [], []
    for task in done:
        r = table[task]
        eps = {v: r[v]["episodes"] for v in cv.VARIANTS}
        ok.append(eps["full"] is not None and all(eps[v] is None or 2 * eps["full"] <= eps[v]
                                                  for v in ("sac", "s", "sr")))
        cells.append(f"{task} " + "/".join(str(eps[v]) if eps[v] is not None else f">{r[v]['max_episodes']}"
                                           for v in cv.VARIANTS) + f", x{r['full']['auc_ratio_to_sac']:.2f}")
    slower = [t for t, good in zip(done, ok) if not good]
    why = "; ".join(_why(t, sums, H) for t in slower) or "-"
    rows.append(f"| {PAPER_CLAIMS[1]} | episodes to half the oracle, SAC/s/sr/full; full's area under the curve "
                f"over SAC's: {'; '.join(cells) or 'pending'} | {_holds(ok, len(tasks))} | {why} |")
    # 3. final test score above every other variant's
    cells, ok = [], []
    for task in done:
        other = max(("sac", "s", "sr"), key=lambda v: np.mean(test[(task, v)]))
        ok.append(bool(np.mean(test[(task, "full")]) > np.mean(test[(task, other)])))
        cells.append(f"{task} {_spread(test[(task, 'full')])} vs {other} {_spread(test[(task, other)])} "
                     f"({len(test[(task, 'full')])} seed{'s' * (len(test[(task, 'full')]) > 1)})")
    why = "; ".join(f"{t} as above" if t in slower else _why(t, sums, H)
                    for t, good in zip(done, ok) if not good) or "-"
    rows.append(f"| {PAPER_CLAIMS[2]} | test score (mean +- sd over seeds), full vs the best other variant: "
                f"{'; '.join(cells) or 'pending'} | {_holds(ok, len(tasks))} | {why} |")
    # 4. the largest gains over SAC on rolling and cutting
    gains = {t: float(np.mean(test[(t, "full")]) - np.mean(test[(t, "sac")])) for t in done}
    top = sorted(gains, key=gains.get, reverse=True)[:2]
    verdict = ("yes" if set(top) == {"rolling", "cutting"} else "no") if len(done) == len(tasks) == 4 else \
        f"pending ({len(done)} of {len(tasks)} tasks)"
    rows.append(f"| {PAPER_CLAIMS[3]} | test gain of full over SAC: "
                f"{', '.join(f'{t} {g:+.2f}' for t, g in gains.items()) or 'pending'} | {verdict} | - |")
    return "\n".join(rows)


def _holds(ok: list[bool], n_tasks: int) -> str:
    if not ok:
        return "pending"
    word = "yes" if all(ok) else f"no ({sum(ok)} of {len(ok)} tasks)"
    return word if len(ok) == n_tasks else f"{word} so far ({len(ok)} of {n_tasks} tasks measured)"


def _window_sensitivity(curves: list, thr: float) -> str:
    """Where full's and SAC's curves first reach the threshold, for three centred windows."""
    lines = []
    for task in sorted({c.task for c in curves}):
        cells = []
        for w in (5, 10, cv.WINDOW):
            r = cv.episodes_to_threshold([c for c in curves if c.task == task], thr, w)[task]
            cells.append(f"window {w}: " + ", ".join(f"{cv.LABELS[v]} {r[v]['episodes']}"
                                                      for v in ("sac", "full") if v in r))
        lines.append(f"- {task}: " + "; ".join(cells) + " (None: not reached)")
    return "\n".join(lines)


def _videos(results: dict, d: Path) -> str:
    """Links to the evaluations' episode videos (evaluate.videos) that exist beside this report's run."""
    links = [f"[{task}/{variant}/seed{seed} {Path(v).stem}]({os.path.relpath(v, d)})"
             for (task, variant, seed), summ in sorted(results.items()) for v in summ.get("videos") or []
             if Path(v).is_file()]
    return "Videos (dough, tool, the goal as a ghost): " + ", ".join(links) if links else ""


def _learning(r, d: Path, figs: Path, results: dict, references: dict | None) -> tuple[str, list, dict]:
    """Section 4 (learning curves, episodes to the threshold, the verdict), its curves and its table."""
    thr, table, curves = r.evaluate.threshold, {}, []
    if r.run.tasks and r.run.demos:  # a demos study (issue #37): its own table, no Fig. 3 claims
        curves = cv.collect([Path(r.run.parts) if r.run.parts else d / "finetune"])
        learning = _demos_study(r, curves, results, references or {})
    elif r.run.tasks:
        curves = cv.collect([Path(r.run.parts) if r.run.parts else d / "finetune"])
        cv.plot(curves, figs / "learning_curves.png", thr)
        table = cv.episodes_to_threshold(curves, thr)
        learning = f"""![learning curves](figures/learning_curves.png)

{cv.table_markdown(table, thr)}

Did SoftGPT-full need fewer real episodes than SAC?

{_verdict(table)}

How the crossing moves with the centred window (the table uses {cv.WINDOW}):

{_window_sensitivity(curves, thr)}"""
    else:
        learning = "(none: this recipe's run.tasks is empty, so nothing was finetuned)"
    return learning, curves, table


def _best_snapshots(r, results: dict, figs: Path) -> list[Path]:
    """Copy the snapshots shown into figs/ (in a study: each task's best policy, Fig. 4) and drop older ones."""
    snaps = []
    shown = results
    if r.run.parts:  # a study: each task's best policy (Fig. 4), from its committed copy (write_part)
        best: dict = {}
        for key, summ in results.items():
            score = summ["results"]["policy"]["mean"]["norm_inc_iou"]
            if key[0] not in best or score > best[key[0]][0]:
                best[key[0]] = (score, key)
        shown = {key: {**results[key], "snapshots": str(Path(r.run.parts) / key[0] / key[1] / f"seed{key[2]}"
                                                         / SNAPSHOTS)} for _, key in best.values()}
    for (task, variant, seed), summ in shown.items():
        if summ.get("snapshots") and Path(summ["snapshots"]).exists():
            dst = figs / f"snapshots_{task}_{variant}_seed{seed}{Path(summ['snapshots']).suffix}"
            shutil.copyfile(summ["snapshots"], dst)
            snaps.append(dst)
    for old in figs.glob("snapshots_*"):  # an earlier report's best policy that is no longer shown
        if old not in snaps:
            old.unlink()
    return snaps


def write_report(path: Path, pipe, data: Path | None, graphs: Path | None, model: Path | None, results: dict,
                 think: Path | None = None, references: dict | None = None) -> Path:
    """Assemble report.md and its figures from the run's files (data, graphs, model None: a run
    without its own data stages, run.data = false); with run.parts, from the parts there."""
    d = path.parent
    figs = d / "figures"
    figs.mkdir(exist_ok=True)
    r = pipe.recipe
    thr = r.evaluate.threshold
    learning, curves, table = _learning(r, d, figs, results, references)
    snaps = _best_snapshots(r, results, figs)
    timing = _timing(pipe)
    logs = Path(r.run.parts) if r.run.parts else d / "finetune"
    sums = policy_sums(logs) if r.run.tasks and not r.run.demos else {}
    paper = paper_against_here(curves, results, r.run.tasks, thr, sums=sums, H=r.finetune.think_horizon) \
        if r.run.tasks and results and not r.run.demos else ("(a demos study: section 4)" if r.run.demos
                                                             else NOTHING_EVALUATED)
    on_policy = "" if not sums else f"""
World model on the policy's own contact frames (a positive gain: better than persistence), and the
H-step return thinking credits from each real state (open loop on the real tool poses: 2 eta on the
imagined latents) against the real one (r + eta on the real latents), mean per start; the reward
model's share is the gap with the real latents in place of the imagined ones:

{_world_model_on_policy(sums)}
"""
    text = f"""# SoftGPT run report: recipe `{r.name}`

softgpt {__version__}, seed {pipe.seed}, device {pipe.device}, machine: {platform.machine()},
{os.cpu_count()} CPU cores, Python {platform.python_version()}. Recipe hash
`{r.section_hash('sim', 'explore', 'skeleton', 'pretrain', 'finetune', 'evaluate', 'run')}`.

## 1. Exploration dataset (Table 1 layout)

{_table1(data) if data else _no_data(think)}

## 2. Skeleton quality (validation episodes, dough units)

{_skeleton_quality(graphs) if graphs else _no_data(think)}

## 3. World model against persistence (held-out episodes, contact frames)

{_world_model(model, think) if model else _shipped_figures(think)}

## 4. Learning curves

{learning}
{on_policy}
{_levers(r.run.levers, r, curves, results) if r.run.tasks else ""}

## 5. Final metrics (test seeds disjoint from training; mean over test episodes and seeds)

The paper against here (the README's table), on the seeds all four variants have finished. Test
scores: normalized incremental IoU on the 16 test goals of each seed, never trained on; curves:
training episodes after the warm-up, centred mean of {cv.WINDOW}:

{paper}

{_final_metrics(results, references) if results else NOTHING_EVALUATED}

{chr(10).join(f'![{p.stem}](figures/{p.name})' for p in snaps)}

{_videos(results, d)}

## 6. Time per stage

{chr(10).join(timing)}
"""
    atomic_write(path, text)
    atomic_write(d / "learning_curves.json", json.dumps(table, indent=1))
    return path
