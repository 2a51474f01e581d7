"""``models/README.md``: the model card of the shipped SoftGPT, written from measured files only.

Every figure in the card comes from ``softgpt.json`` (what pretrain recorded, and the held-out
evaluations ``softgpt export-model`` ran on the shipped files) and from the data files
themselves; nothing is typed by hand, so remaking the models remakes the card.
"""
from __future__ import annotations

from pathlib import Path

TARGETS = {"latent/1step_gain": 0.25, "latent/4step_gain": 0.45, "skeleton/1step_gain": 0.20}
"""Gains over persistence the shipped model is meant to reach on fresh data (issue #29)."""
REMAKE = "bash scripts/make-models.sh"
"""The one command that remakes models/ (data run, fresh data, export)."""
COLUMNS = (("frames/1step", "contact steps"), ("latent/1step_gain", "latent 1-step"),
           ("latent/4step_gain", "latent 4-step"), ("skeleton/1step_gain", "skeleton 1-step"),
           ("skeleton/4step_gain", "skeleton 4-step"))


def fresh_reports(evaluation: dict) -> list[dict]:
    """The fresh-data evaluations of a shipped model's JSON, in the order they were given (a model
    exported before several --fresh files were taken holds one, as a dict)."""
    fresh = evaluation.get("fresh") or []
    return [fresh] if isinstance(fresh, dict) else list(fresh)


def _gain(v) -> str:
    return "n/a" if v is None else f"{100 * v:+.1f}%"


def _figures(m: dict) -> str:
    """One metrics dict as the COLUMNS' markdown cells."""
    return " | ".join(str(m[k]) if k.startswith("frames") else _gain(m[k]) for k, _ in COLUMNS)


def figures_table(report: dict) -> str:
    """A world_model.json report (evaluate/world_model.py) as a markdown table, cells then overall."""
    head = "| tool/shape | " + " | ".join(h for _, h in COLUMNS) + " |"
    lines = [head, "|---" * (len(COLUMNS) + 1) + "|"]
    rows = [*report["cells"].items(), ("**overall**", report["overall"])]
    for name, m in rows:
        lines.append(f"| {name} | {_figures(m)} |")
    return "\n".join(lines)


def _overall_table(first: str, reports: list[tuple[str, dict]]) -> str:
    """One overall row per (label, report): its episodes and COLUMNS."""
    rows = [f"| {first} | episodes | " + " | ".join(h for _, h in COLUMNS) + " |", "|---" * (len(COLUMNS) + 2) + "|"]
    rows += [f"| {label} | {r['episodes']} | {_figures(r['overall'])} |" for label, r in reports]
    return "\n".join(rows)


def target_lines(report: dict) -> list[str]:
    """One line per target of TARGETS: met, or missed by how much (overall and weakest cell)."""
    out = []
    for key, want in TARGETS.items():
        got = report["overall"].get(key)
        cells = {c: m.get(key) for c, m in report["cells"].items() if m.get(key) is not None}
        weakest = min(cells, key=cells.get) if cells else None
        verdict = "met" if got is not None and got >= want else \
            f"**missed** by {100 * (want - got):.1f} points" if got is not None else "not measured"
        line = f"- {key} >= {100 * want:.0f}%: {_gain(got)}, {verdict}"
        if weakest is not None:
            line += f"; weakest cell {weakest} {_gain(cells[weakest])}"
        out.append(line)
    return out


def _files_table(out_dir: Path, names: list[str], params: dict) -> str:
    from softgpt_cli import dataformat as fmt
    lines = ["| file | parameters | size | sha256 |", "|---|---|---|---|"]
    for name in names:
        p = out_dir / name
        n = params.get(name)
        lines.append(f"| `{name}` | {'' if n is None else f'{n:,}'} | {p.stat().st_size / 1e6:.2f} MB | "
                     f"`{fmt.file_sha256(p)}` |")
    return "\n".join(lines)


def _composition_table(comp: dict) -> str:
    from softgpt_cli.world import TABLE1
    total = sum(c["contact"] for c in comp.values()) or 1
    lines = ["| tool | shape | Table 1 contact samples | episodes | steps | contact samples | share |",
             "|---|---|---|---|---|---|---|"]
    for (tool, shape), paper in TABLE1.items():
        c = comp.get((tool, shape), {"episodes": 0, "steps": 0, "contact": 0})
        lines.append(f"| {tool} | {shape} | {paper:,} | {c['episodes']:,} | {c['steps']:,} | {c['contact']:,} | "
                     f"{100 * c['contact'] / total:.1f}% |")
    lines.append(f"| **all** | | {sum(TABLE1.values()):,} | {sum(c['episodes'] for c in comp.values()):,} | "
                 f"{sum(c['steps'] for c in comp.values()):,} | {total:,} | 100% |")
    return "\n".join(lines)


def write_card(out_dir: Path, meta: dict, composition: dict, params: dict) -> Path:
    """Write ``out_dir/README.md`` from the shipped model's JSON (``meta``, with its "evaluation")."""
    from softgpt_cli.checkpoint import atomic_write
    from softgpt_cli.config import recipe_from_dict
    import json

    recipe = json.loads(meta["recipe"]) if isinstance(meta.get("recipe"), str) else meta.get("recipe", {})
    r = recipe_from_dict(recipe)
    ev = meta.get("evaluation", {})
    m = meta.get("metrics", {})
    sim = meta.get("sim") or {}
    sim_keys = ("preset", "grid", "n_particles", "E", "nu", "yield_stress", "gravity", "floor_friction",
                "tool_friction", "action_time", "lqt_points", "surface_points", "tracked_surface", "alpha")
    contact = sum(c["contact"] for c in composition.values())
    fresh = fresh_reports(ev)
    test = ev.get("test")
    window = meta["model_config"].get("window")
    text = f"""# The shipped SoftGPT (model card)

The pre-trained world model every `softgpt finetune` and the quick recipe think with unless they
are given another (`--model`, `run.world_model`). Two pairs of files: the SoftGPT (heterogeneous
graph encoder + GPT-2, paper II-A) and the Point2Skeleton visual model whose 30-point skeletons it
was trained on; finetune takes both together. Weights are safetensors, settings JSON: loading
them runs no code. No optimiser state. This card is written by `softgpt export-model` from the
files themselves.

{_files_table(out_dir, ["softgpt.safetensors", "softgpt.json", "skeleton.safetensors", "skeleton.json"], params)}
{goal_head_section(out_dir)}
## How it was made

- Recipe `{r.name}` (`recipes/{r.name}.toml`), seed {meta.get('run_config', {}).get('seed', '?')}, softgpt
  {meta.get('softgpt_version', '?')}, git commit `{(meta.get('data', {}).get('git_commit') or '?')[:12]}`.
- Data volume: {contact:,} contact samples, {contact / 57366:.2f} of the paper's Table 1 (57,366), from
  {_sources(meta.get('data', {}).get('sources'), r.explore.scale)} {_volume_note(contact / 57366)}
- Pre-trained {m.get('best_step', '?')} of {r.pretrain.steps:,} steps kept (best validation step; validation
  1-step latent error {m.get('valid/latent_1step_vs_persistence', float('nan')):.3f} x persistence),
  window {window} steps, {params.get('softgpt.safetensors', 0):,} parameters.
- Sim settings of the data (finetune and evaluate warn in one line when a run's differ):
  {', '.join(f'{k}={sim[k]}' for k in sim_keys if k in sim) or 'not recorded'}.

## Data: Table 1 composition

{_composition_table(composition)}

Splits by episode (the graph file's seeded split): {m.get('split/train_episodes', '?')} training,
{m.get('split/valid_held_out_episodes', '?')} validation (early stopping) and
{m.get('split/test_held_out_episodes', '?')} test episodes; the test episodes were never trained on
nor used to choose the step.

## Held-out figures

Gain over persistence ("nothing changes"): the share of persistence's error the model removes,
open loop from every contact step, 1 and 4 steps ahead, in latent space (the encoder's node
latents) and skeleton space (decoded 30-point skeletons against the next frames').

### Test split of its own data ({'n/a' if not test else f"{test['episodes']} episodes"})

{figures_table(test) if test else '(not measured)'}
{_other_tests(ev.get('tests') or [])}

### Fresh data it never saw ({_fresh_count(fresh)})

{_fresh_text(fresh) if fresh else '(not measured: export with --fresh DATA)'}

## Remake

    {REMAKE}

explores the training data (the script's header says how), pre-trains, explores the fresh data with
other seeds, and exports both models with this card (`softgpt export-model CHECKPOINT --fresh FILE ...
-o models`).

## Not valid for

- other physics or camera: the sim settings above are the model's world (grid, particles,
  material, friction, action time, surface cloud); a run that changes them gets a warning, and
  the figures above do not carry over;
- tools or shapes outside Table 1's eight cells, and more than one tool at a time;
- skeletons from another visual model (latents and skeletons must come from `skeleton.safetensors`);
- open-loop rollouts much longer than its {window}-step window, where nothing here was measured;
- real dough: it has only seen MLS-MPM dough.
"""
    return atomic_write(Path(out_dir) / "README.md", text)


GOAL_HEAD_BEGIN, GOAL_HEAD_END = "<!-- goal head -->", "<!-- /goal head -->"


def goal_head_section(out_dir: Path) -> str:
    """The card's note on the goal head beside the model (from goal_head.json; empty when there is none),
    between markers, so that ``softgpt goal-head`` can write it again (:func:`update_goal_head_section`)."""
    import json
    path = Path(out_dir) / "goal_head.json"
    if not path.is_file():
        return ""
    meta = json.loads(path.read_text())
    rank = {t: f["ranking"] for t, f in meta["figures"].items()}
    cells = ", ".join(f"{t} {r['both']:.2f} / {r['skeleton']:.2f}" for t, r in rank.items())
    return f"""{GOAL_HEAD_BEGIN}
Beside them, `goal_head.safetensors` + `goal_head.json`: the goal head (issue #47), an MLP from this
model's latent to the metric's terms of a state (mass views and moments), which `softgpt plan` scores
its samples with. Its card is [goal_head.md](goal_head.md). How well the planner's distance ranks the
states reached from one start as the score does (Spearman, test starts), with the head beside the
skeleton against the skeleton alone: {cells}.
{GOAL_HEAD_END}
"""


def update_goal_head_section(out_dir: Path) -> None:
    """Write the goal head's note into an existing card (README.md), in place of the last one."""
    from softgpt_cli.checkpoint import atomic_write
    card = Path(out_dir) / "README.md"
    if not card.is_file():
        return
    text = card.read_text()
    if GOAL_HEAD_BEGIN in text:
        a, b = text.index(GOAL_HEAD_BEGIN), text.index(GOAL_HEAD_END) + len(GOAL_HEAD_END) + 1
        text = text[:a] + goal_head_section(out_dir) + text[b:]
    elif "\n## How it was made" in text:
        text = text.replace("\n## How it was made", "\n" + goal_head_section(out_dir) + "\n## How it was made", 1)
    atomic_write(card, text)


def _sources(sources, scale: float) -> str:
    """The graph files it was trained on, each with its explorers' seeds and size (one: the data recipe's
    explore.scale)."""
    if not sources or len(sources) == 1:
        return f"the data recipe's explorers (explore.scale = {scale})."
    return "; ".join(f"`{s['path']}` (explore seeds {', '.join(map(str, s['explore_seeds']))}: {s['episodes']:,} "
                     f"episodes, {s['contact']:,} contact samples)" for s in sources) + "."


def _volume_note(scale: float) -> str:
    if scale >= 1:
        return ""
    return ("Not the full volume (scale 1.0): the explore of a data run at 0.35 took 32 min on this 2-core "
            "machine (2026-12-24, beside another explorer), skeletonise and pretrain 20-25 min more; what the "
            "extra volume would buy is not measured.")


def _other_tests(tests: list[dict]) -> str:
    """The test splits of the other graph files it was trained on, one overall row each."""
    if len(tests) < 2:
        return ""
    return ("\nThe test split of each graph file it was trained on (the table above is the first's):\n\n"
            + _overall_table("graph file", [(f"`{t['data']}`", t) for t in tests]) + "\n")


def _fresh_count(fresh: list[dict]) -> str:
    return "n/a" if not fresh else f"{len(fresh)} file(s), {sum(f['episodes'] for f in fresh)} episodes"


def _per_file(report: dict) -> str:
    """'seed S, N contact steps over C cells' of one fresh evaluation."""
    seeds = ", ".join(str(x) for x in report.get("data_recipe_seed") or []) or "?"
    cells = [m["frames/1step"] for m in report["cells"].values()]
    return (f"`{Path(report['data']).name}` (sha256 `{report['data_sha256'][:12]}`): explorers started anew with "
            f"seed {seeds}; {len(report['cells'])} cells, {min(cells, default=0)}-{max(cells, default=0)} contact "
            f"steps per cell")


def _fresh_text(fresh: list[dict]) -> str:
    """The fresh files: one overall row each, their cells side by side, each file's targets."""
    files = "\n".join(f"{i + 1}. {_per_file(r)}" for i, r in enumerate(fresh))
    overall = _overall_table("file", [(str(i + 1), r) for i, r in enumerate(fresh)])
    cells = sorted({c for r in fresh for c in r["cells"]})
    by_cell = ["| tool/shape | " + " | ".join(f"file {i + 1}" for i in range(len(fresh))) + " |",
               "|---" * (len(fresh) + 1) + "|"]
    for c in cells:
        by_cell.append(f"| {c} | " + " | ".join(
            "-" if c not in r["cells"] else f"{_gain(r['cells'][c]['latent/1step_gain'])} / "
            f"{_gain(r['cells'][c]['skeleton/1step_gain'])}" for r in fresh) + " |")
    targets = "\n".join(f"File {i + 1}:\n\n" + "\n".join(target_lines(r)) + "\n" for i, r in enumerate(fresh))
    return (f"No episode of the training data came from these explorers:\n\n{files}\n\nOverall, per file:\n\n"
            + overall + "\n\nPer cell, latent / skeleton 1-step gain:\n\n" + "\n".join(by_cell)
            + f"\n\nTargets on fresh data:\n\n{targets}" + _why(fresh))


def _why(fresh: list[dict]) -> str:
    """Where the fresh-data gains come from: each file's cells cut into four runs of episodes in the
    order the explorer recorded them, latent 1-step gain and persistence's error (the dough's change
    per step) from the first run to the last. An explorer that has just begun mostly grazes the dough."""
    rows, earlier = [], 0
    for i, r in enumerate(fresh):
        q = r.get("by_quarter") or []
        keys = ("latent/1step_gain", "latent/1step_persistence")
        if len(q) == 4 and all(x.get(k) is not None for x in q for k in keys):
            earlier += q[0]["latent/1step_gain"] < q[3]["latent/1step_gain"]
            rows.append(f"| {i + 1} | " + " | ".join(
                f"{_gain(x['latent/1step_gain'])} ({x['latent/1step_persistence']:.3f})" for x in q) + " |")
    if not rows:
        return ""
    return (f"\nWhy: the model does worst on the steps of explorers that have just begun (the first quarter of "
            f"each cell's episodes below the last on {earlier} of {len(rows)} files), which mostly graze the dough; "
            f"docs/results/worldmodel/ measures the levers against it. Latent 1-step gain per quarter of each "
            "cell's episodes in recorded order (persistence's 1-step latent error, the change per step):\n\n"
            "| file | quarter 1 | quarter 2 | quarter 3 | quarter 4 |\n"
            "|---|---|---|---|---|\n" + "\n".join(rows) + "\n")
