"""``softgpt run RECIPE``: every stage in order, each skipped when already done.

A stage is done when its outputs exist and ``run.json`` records the same key
for it: the sha256 of its settings and of its input files. A killed run is
simply rerun: finished stages are skipped, the interrupted one resumes (each
stage is resumable on its own), the ones after it run.

Layout of RUN_DIR::

    run.json                       stage keys, outputs and timings
    data/interaction.h5            explore
    data/graphs.h5, graphs.skel.pt skeletonise (+ the visual model)
    models/softgpt.pt              pretrain (+ softgpt.metrics.json); finetune thinks with it, or
                                   with run.world_model (the shipped one in models/, or a path)
    goals/TASK/seedS.h5            the goal bank of finetune seed S at the recipe's sim settings (+ .png)
    demos/TASK/seedS_K.h5          run.demos: the first K scripted demonstrations of seed S
    finetune/TASK/PART/seedS/      policy.pt + policy.log.jsonl (PART: the variant, or VARIANT+Kdemos)
    results/TASK/references_seedS/ the oracle, default program and random on seed S's test goals
    results/TASK/VARIANT_seedS/    evaluate (per policy)
    report.md, figures/            the report (beside run.parts when that is set)

run.parts keeps each finished part's small results to commit (a study that spans sessions:
``Pipeline.part``), and ``--only`` runs some parts only.
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Callable

from softgpt_cli import dataformat as fmt
from softgpt_cli.checkpoint import atomic_write
from softgpt_cli.common import Console, log
from softgpt_cli.config import Recipe
from softgpt_cli.errors import UserError
from softgpt_cli.world import cells, check_pair, get_task


def references_settings(recipe) -> dict:
    """What a references stage is made with: the sim and evaluate sections, and the finetune settings
    that make the recipe's prior (evaluate.references.recipe_prior: the prior, its residual, the goal reader),
    so a run on another prior makes its references again and one on more episodes does not."""
    from softgpt_cli.evaluate.references import PRIOR_SETTINGS
    return {"recipe": recipe.section_hash("sim", "evaluate"),
            "prior": {k: getattr(recipe.finetune, k) for k in PRIOR_SETTINGS},
            **({"solve": recipe.section_hash("solve")} if recipe.evaluate.solver else {})}


class Pipeline:
    def __init__(self, recipe: Recipe, run_dir: Path, seed: int, device: str, only: tuple[str, ...] = (),
                 report_only: bool = False, check_only: bool = False):
        self.recipe, self.dir, self.seed, self.device = recipe, run_dir, seed, device
        self.only, self.report_only = tuple(only), report_only
        if report_only and not recipe.run.parts:
            raise UserError("--report builds the report from run.parts; this recipe keeps no parts (run.parts = \"\")")
        if check_only and (report_only or not recipe.run.parts):
            raise UserError("give --check or --report, not both" if report_only else
                            "--check reads run.parts; this recipe keeps no parts (run.parts = \"\")")
        if report_only and only:
            raise UserError("--report builds the report from every committed part; give it without --only")
        for spec in self.only:
            _check_only(spec, recipe.run)
        if not recipe.run.data and not recipe.run.world_model:
            raise UserError("run.data = false runs no pretrain, so run.world_model must name the model to think "
                            "with (\"shipped\" or a path)")
        if recipe.run.variants:  # the goal reader's bank: refused now, not after the stages before finetune
            from softgpt_cli.finetune.goal_input import check_training_goals
            check_training_goals(recipe.finetune, recipe.goals.train)
        for lever in recipe.run.levers:  # read by the report: a bad one fails now, not after the parts
            if not Path(lever).is_file():
                raise UserError(f"run.levers: recipe file {lever!r} does not exist")
        from softgpt_cli.seeds import check_seed
        check_seed(seed)
        for s in recipe.run.seeds:
            check_seed(s, "run.seeds")
        from softgpt_cli.common import default_envs
        self.envs = recipe.run.envs or default_envs()
        self.manifest_path = run_dir / "run.json"
        self.stages_done = 0
        self.jobs = self.explore_jobs()  # bad cells, tasks or variants fail before anything is written
        for task in recipe.run.tasks:
            get_task(task)
        policy_parts(recipe.run)  # an unknown variant, or "bc" without demonstrations: refused now
        run_dir.mkdir(parents=True, exist_ok=True)
        self.manifest = json.loads(self.manifest_path.read_text()) if self.manifest_path.exists() else {"stages": {}}

    def _save(self) -> None:
        atomic_write(self.manifest_path, json.dumps(self.manifest, indent=1))

    def stage(self, name: str, settings: dict, inputs: list[Path], outputs: list[Path],
              fn: Callable[[], None]) -> bool:
        """Run ``fn`` unless ``outputs`` exist with the same key; returns whether it ran."""
        blob = json.dumps({"settings": settings, "inputs": [fmt.file_sha256(p) for p in inputs]}, sort_keys=True)
        key = hashlib.sha256(blob.encode()).hexdigest()
        rec = self.manifest["stages"].get(name)
        if rec and rec["key"] == key and all(p.exists() for p in outputs):
            log(f"[dim]{name}: already complete ({rec['seconds']:.0f} s earlier), skipped[/dim]")
            self.stages_done += 1
            return False
        log(f"[bold]stage {name}[/bold]")
        Console.progress_note(self.stages_done, self.n_stages(), "stages")
        t0 = time.perf_counter()
        fn()
        prev = rec["seconds"] if rec and rec.get("key") == key else 0.0  # time before a kill is lost
        self.manifest["stages"][name] = {"key": key, "outputs": [str(p) for p in outputs],
                                         "seconds": prev + time.perf_counter() - t0}
        self._save()
        self.stages_done += 1
        return True

    def n_stages(self) -> int:
        r = self.recipe.run
        return 3 * r.data + len(r.tasks) * len(r.seeds) * (2 + r.planner + 2 * len(policy_parts(r)) + len(r.demos))

    # ------------------------------------------------------------ the stages
    def run(self) -> Path:
        r, d = self.recipe, self.dir
        data, graphs = d / "data" / "interaction.h5", d / "data" / "graphs.h5"
        skel = graphs.with_suffix(".skel.pt")
        model = d / "models" / "softgpt.pt"
        if r.run.data and not self.report_only:
            self.data_stages(data, graphs, skel, model)
        think, think_skel = self.world_model(model, skel)
        results, references, planners = {}, {}, {}
        for task in r.run.tasks:
            for s in r.run.seeds:
                jobs = [(task, p, s) for p in policy_parts(r.run) if self.chosen(task, p[0], s)]
                if not jobs and not self.chosen(task, None, s):
                    continue
                if self.report_only:  # only what is committed: nothing runs
                    references[(task, s)] = self.part(task, "references", s, None)
                    if r.run.planner:
                        planners[(task, s)] = self.part(task, "planner", s, None)
                    for _, (name, _, _), _ in jobs:
                        results[(task, name, s)] = self.part(task, name, s, None)
                    continue
                bank = self.bank_stage(task, s)
                references[(task, s)] = self.part(task, "references", s, lambda: self.reference_stage(
                    task, s, bank))
                if r.run.planner and self.chosen(task, "planner", s):
                    planners[(task, s)] = self.part(task, "planner", s, lambda: self.planner_stage(
                        task, s, bank, think, think_skel))
                for _, p, _ in jobs:
                    results[(task, p[0], s)] = self.part(task, p[0], s, lambda p=p: self.policy_stages(
                        task, p, s, bank, think, think_skel))
        results = {k: v for k, v in results.items() if v is not None}
        references = {k: v for k, v in references.items() if v is not None}
        for k, plan in planners.items():  # the planner's row beside the references' (the report's "reference" rows)
            if plan is not None:
                ref = references.get(k, {"results": {}})
                references[k] = {**ref, "results": {**ref["results"], "planner": plan["results"]["planner"]}}
        if self.only:
            log(f"ran the parts chosen by --only ({', '.join(self.only)}); the report needs them all")
            return self.manifest_path
        from softgpt_cli.pipeline.report import write_report
        where = Path(r.run.parts).parent if r.run.parts else d
        report = where / "report.md"
        t0 = time.perf_counter()
        own = r.run.data and not self.report_only
        write_report(report, self, data if own else None, graphs if own else None, model if own else None,
                     results, think, references)
        log(f"report: {report} ({time.perf_counter() - t0:.1f} s)")
        return report

    def data_stages(self, data: Path, graphs: Path, skel: Path, model: Path) -> None:
        """explore -> skeletonise -> pretrain: the run's own data and world model."""
        r = self.recipe
        from softgpt_cli.explore.run import explore
        jobs = self.jobs
        self.stage("explore", {"recipe": r.section_hash("sim", "explore"), "jobs": [j.__dict__ for j in jobs],
                               "seed": self.seed}, [], [data],
                   lambda: explore(data, jobs, r, self.seed, self.device, envs=self.envs))

        from softgpt_cli.skeleton.run import skeletonise_file
        self.stage("skeletonise", {"recipe": r.section_hash("skeleton"), "seed": self.seed}, [data], [graphs, skel],
                   lambda: skeletonise_file(data, graphs, r, self.seed, self.device))

        from softgpt_cli.worldmodel.train import pretrain
        self.stage("pretrain", {"recipe": r.section_hash("pretrain"), "seed": self.seed}, [graphs], [model],
                   lambda: pretrain([graphs], model, r, self.seed, self.device))

    def bank_stage(self, task: str, seed: int) -> Path:
        """The goal bank of ``task`` for finetune seed ``seed`` (its own goals, from that seed)."""
        from softgpt_cli.sim.banks import make_bank
        bank = self.dir / "goals" / task / f"seed{seed}.h5"
        self.stage(f"goals/{task}/seed{seed}", {"recipe": self.recipe.section_hash("sim", "goals"), "seed": seed},
                   [], [bank], lambda: make_bank(bank, task, self.recipe, seed, self.device, envs=self.envs))
        return bank

    def reference_stage(self, task: str, seed: int, bank: Path) -> Path:
        """The oracle, default program, random actions and the in-class ceiling (on the recipe's prior:
        evaluate.references.recipe_prior) on the seed's test goals (once per task and seed)."""
        from softgpt_cli.evaluate.run import evaluate
        out = self.dir / "results" / task / f"references_seed{seed}"
        self.stage(f"evaluate/{task}/references/seed{seed}", references_settings(self.recipe),
                   [bank], [out / f"{task}.json"],
                   lambda: evaluate(task, None, out, self.recipe, seed, self.device, references=True, goals=bank,
                                    envs=self.envs))
        return out

    def planner_stage(self, task: str, seed: int, bank: Path, think: Path, think_skel: Path) -> Path:
        """The zero-shot planner (softgpt plan, no policy) on the seed's test goals, with the world model
        the finetunes think with (and the goal head beside it, if any): run.planner."""
        from softgpt_cli.plan.run import plan
        out = self.dir / "results" / task / f"planner_seed{seed}"
        self.stage(f"evaluate/{task}/planner/seed{seed}", self.planner_settings(think),
                   [bank, think], [out / f"{task}.json"],
                   lambda: plan(task, out, self.recipe, seed, self.device, model=think, goals=bank, envs=self.envs,
                                skeleton=think_skel, references=False))
        return out

    def planner_settings(self, think: Path) -> dict:
        """What the planner part is made with beyond a part's key: the plan section and the goal head's file."""
        from softgpt_cli.worldmodel.goal_head import HEAD_FILE
        head = Path(think).parent / HEAD_FILE
        return {"recipe": self.recipe.section_hash("sim", "evaluate", "plan"),
                "head": fmt.file_sha256(head) if head.is_file() else None}

    def demos_stage(self, task: str, seed: int, count: int) -> Path:
        """The scripted demonstrator's first ``count`` demonstrations of ``seed`` (run.demos)."""
        from softgpt_cli.demos.record import make_demos
        out = self.dir / "demos" / task / f"seed{seed}_{count}.h5"
        self.stage(f"demos/{task}/seed{seed}_{count}", {"recipe": self.recipe.section_hash("sim"), "seed": seed,
                                                         "count": count}, [], [out],
                   lambda: make_demos(out, task, self.recipe, seed, count, self.device))
        return out

    def policy_stages(self, task: str, part: tuple[str, str, int], seed: int, bank: Path, think: Path,
                      think_skel: Path) -> Path:
        """finetune then evaluate one (task, part, seed); ``part``: (name, variant, demonstrations) of
        policy_parts. Returns the folder of its evaluation."""
        from dataclasses import replace

        from softgpt_cli.evaluate.run import evaluate
        from softgpt_cli.finetune.run import finetune
        name, variant, count = part
        r, episodes, demos = self.recipe, None, []
        if count:
            demos = [self.demos_stage(task, seed, count)]
            r = replace(r, finetune=replace(r.finetune, demos=str(demos[0])))
            if variant == "bc":  # the cloned policy alone
                variant, episodes = "sac", 0
        pol = self.dir / "finetune" / task / name / f"seed{seed}" / "policy.pt"
        self.stage(f"finetune/{task}/{name}/seed{seed}", {"recipe": self.recipe.section_hash("sim", "finetune"),
                                                          "variant": name},
                   [think, think_skel, bank, *demos], [pol],
                   lambda: finetune(task, variant, think, think_skel, pol, r, seed, self.device, episodes=episodes,
                                    goals=bank, envs=self.envs))
        out = self.dir / "results" / task / f"{name}_seed{seed}"
        self.stage(f"evaluate/{task}/{name}/seed{seed}", {"recipe": r.section_hash("sim", "evaluate"),
                                                         "references": False},
                   [pol, bank], [out / f"{task}.json"],
                   lambda: evaluate(task, pol, out, r, seed, self.device, references=False, goals=bank,
                                    envs=self.envs, video=r.evaluate.videos))
        return out

    def check(self) -> list[tuple[str, str]]:
        """(TASK/PART/seedS, state) of each part the recipe asks for (or --only chooses), read from run.parts
        without running anything: "committed" (made with this run's key: a run reads it), "stale"
        (committed with another key, e.g. a setting changed since: a run makes it again) or "missing"."""
        r = self.recipe
        self.world_model(self.dir / "models" / "softgpt.pt", self.dir / "data" / "graphs.skel.pt")
        if self.think_sha is None:
            log(f"the world model {self.think} is not made yet: every part counts as stale or missing")
        rows = []
        for task in r.run.tasks:
            for s in r.run.seeds:
                names = ["references", *(["planner"] if r.run.planner else []), *(p[0] for p in policy_parts(r.run))]
                for name in names:
                    if not self.chosen(task, None if name == "references" else name, s):
                        continue
                    state = self.part_state(self.part_folder(task, name, s), self.part_key(task, name, s))
                    rows.append((f"{task}/{name}/seed{s}", state))
        return rows

    # ------------------------------------------------------------ parts (run.parts, --only)
    def chosen(self, task: str, variant: str | None, seed: int) -> bool:
        """Whether --only asks for this part (no --only: every part). ``variant`` None: any of the task's."""
        if not self.only:
            return True
        for spec in self.only:
            t, v, sd = (spec.split("/") + [None, None])[:3]
            if t == task and (v is None or variant is None or v == variant) and (sd is None or sd == f"{seed}"):
                return True
        return False

    def part_key(self, task: str, name: str, seed: int) -> str:
        """What a committed part must have been made with to stand for this run's: the recipe's sections
        that shape it, the part, and the world model it thought with (not file hashes of made files,
        which differ from machine to machine in float rounding)."""
        from softgpt_cli import seeds
        extra = {"planner": self.planner_settings(self.think)} if name == "planner" else {}
        blob = json.dumps({"recipe": self.recipe.section_hash("sim", "goals", "finetune", "evaluate"),
                           "task": task, "part": name, "seed": seed, "seeds": seeds.VERSION,
                           "world_model": self.think_sha, **extra}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    def part(self, task: str, name: str, seed: int, run: Callable[[], Path] | None) -> dict | None:
        """The evaluation summary of one part (a policy variant, or "references"): read from run.parts
        when a part made with the same key is there (committed by an earlier session), else run and,
        with run.parts, copy its small results there (log, evaluation, timings). ``run`` None
        (--report): None for a part not committed."""
        key = self.part_key(task, name, seed)
        folder = self.part_folder(task, name, seed)
        if self.part_state(folder, key) == "committed":
            log(f"[dim]{task}/{name}/seed{seed}: committed part in {folder}, not run again[/dim]")
            return json.loads((folder / "evaluation.json").read_text())
        if run is None:
            return None
        t0 = time.perf_counter()
        out = run()
        summary = json.loads((out / f"{task}.json").read_text())
        if folder is not None:
            self.write_part(folder, task, name, seed, key, out, summary, time.perf_counter() - t0)
        return summary

    def part_folder(self, task: str, name: str, seed: int) -> Path | None:
        """Where run.parts keeps a part (None: the recipe keeps no parts)."""
        parts = self.recipe.run.parts
        return Path(parts) / task / name / f"seed{seed}" if parts else None

    @staticmethod
    def part_state(folder: Path | None, key: str) -> str:
        """"committed" (the part in ``folder`` was made with ``key``), "stale" (with another) or "missing"."""
        if folder is None or not (folder / "part.json").is_file():
            return "missing"
        return "committed" if json.loads((folder / "part.json").read_text()).get("key") == key else "stale"

    def write_part(self, folder: Path, task: str, name: str, seed: int, key: str, out: Path, summary: dict,
                   seconds: float) -> None:
        """A finished part's small results: evaluation.json, the learning log, part.json (key, timings)."""
        import os
        import platform
        import shutil

        from softgpt_cli import __version__
        folder.mkdir(parents=True, exist_ok=True)
        stages = {k: round(v["seconds"], 1) for k, v in self.manifest["stages"].items()
                  if k.endswith(f"/{task}/{name}/seed{seed}")
                  or (name == "references" and k == f"goals/{task}/seed{seed}")}  # the bank: once per seed
        log_file = self.dir / "finetune" / task / name / f"seed{seed}" / "policy.log.jsonl"
        if log_file.is_file():
            shutil.copyfile(log_file, folder / "policy.log.jsonl")
        snapshots = out / f"{task}_snapshots.png"
        if snapshots.is_file() and name != "references":
            from softgpt_cli.pipeline.report import SNAPSHOTS, small_snapshots
            small_snapshots(snapshots, folder / SNAPSHOTS)
        atomic_write(folder / "evaluation.json", json.dumps(summary, indent=1))
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        atomic_write(folder / "part.json", json.dumps({
            "key": key, "task": task, "part": name, "seed": seed, "recipe": self.recipe.name,
            "stage_seconds": stages, "seconds_this_attempt": round(seconds, 1),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.processor() or platform.system()}",
            "load_after": None if load is None else round(load, 2), "date": time.strftime("%Y-%m-%d"),
            "softgpt_version": __version__, "git_commit": fmt.git_commit()}, indent=1))

    def world_model(self, own: Path, own_skeleton: Path) -> tuple[Path, Path]:
        """(SoftGPT, skeleton model) the finetune stages think with (``run.world_model``, else the run's own
        ``own``), kept as ``self.think`` with its sha256, which is in every part's key."""
        path, skeleton = own, own_skeleton
        if self.recipe.run.world_model:
            from softgpt_cli.worldmodel.model import load_softgpt, resolve_skeleton
            from softgpt_cli.worldmodel.shipped import world_model_path
            path = world_model_path(self.recipe.run.world_model)
            if not path.is_file():
                raise UserError(f"run.world_model {str(path)!r} does not exist; give \"shipped\", \"\" (the run's "
                                f"own pretrain) or the path of a SoftGPT checkpoint")
            if self.recipe.run.data:
                log(f"finetune thinks with {path} (run.world_model), not with the model this run pre-trained")
            skeleton = resolve_skeleton(path, load_softgpt(path)[1], None)
        self.think, self.think_sha = path, fmt.file_sha256(path) if path.is_file() else None
        return path, skeleton

    def explore_jobs(self):
        from softgpt_cli.explore.run import Job, table1_jobs
        r = self.recipe
        chosen = [_cell(c) for c in r.run.cells] if r.run.cells else cells()
        if r.run.explore_samples < 0:  # Table 1's counts x explore.scale
            return table1_jobs(r.explore.scale, chosen)
        return [Job(t, s, r.run.explore_samples, r.explore.episodes) for t, s in chosen]


def _cell(text: str) -> tuple[str, str]:
    """A run.cells entry 'tool/shape', checked against Table 1."""
    parts = text.split("/")
    if len(parts) != 2:
        raise UserError(f"run.cells entry {text!r} is not 'tool/shape', e.g. 'knife/ball'")
    check_pair(*parts)
    return parts[0], parts[1]


def policy_parts(run) -> list[tuple[str, str, int]]:
    """(part name, variant, demonstrations) of each policy part of a task and seed: the variants, or with
    run.demos each variant once per count K, named VARIANT+Kdemos ("bc": cloning alone). One UserError
    for an unknown variant."""
    from softgpt_cli.finetune.variants import get_variant
    for v in run.variants:
        if v == "bc" and not run.demos:
            raise UserError("run.variants \"bc\" is behaviour cloning on demonstrations; it needs run.demos "
                            "(e.g. [1, 5])")
        if v != "bc":
            get_variant(v)
    if not run.demos:
        return [(v, v, 0) for v in run.variants]
    return [(f"{v}+{k}demos", v, k) for k in run.demos for v in run.variants]


def _check_only(spec: str, run) -> None:
    """A --only entry TASK[/VARIANT[/SEED]] that names a part of the recipe, or one UserError."""
    parts = spec.split("/")
    if not 1 <= len(parts) <= 3 or not all(parts):
        raise UserError(f"--only {spec!r} is not TASK[/VARIANT[/SEED]], e.g. rolling/full/0")
    if parts[0] not in run.tasks:
        raise UserError(f"--only {spec!r}: {parts[0]!r} is not one of this recipe's run.tasks ({', '.join(run.tasks)})")
    names = [p[0] for p in policy_parts(run)]
    extra = ("references", "planner") if run.planner else ("references",)
    if len(parts) > 1 and parts[1] not in (*names, *extra):
        raise UserError(f"--only {spec!r}: {parts[1]!r} is not one of this recipe's parts ({', '.join(names)}) "
                        f"or {' or '.join(extra)}")
    if len(parts) > 2 and parts[2] not in {str(s) for s in run.seeds}:
        raise UserError(f"--only {spec!r}: seed {parts[2]} is not one of run.seeds ({run.seeds})")
