"""``softgpt run RECIPE``: every stage in order, each skipped when already done.

A stage is done when its outputs exist and ``run.json`` records the same key
for it: the sha256 of its settings and of its input files. A killed run is
simply rerun: finished stages are skipped, the interrupted one resumes (each
stage is resumable on its own), the ones after it run.

Layout of RUN_DIR::

    run.json                       stage keys, outputs and timings
    data/interaction.h5            explore
    data/graphs.h5, graphs.skel.pt skeletonise (+ the visual model)
    models/softgpt.pt              pretrain (+ softgpt.metrics.json)
    goals/TASK.h5                  the task's goal bank at the recipe's sim settings (+ .png)
    finetune/TASK/VARIANT/seedS/   policy.pt + policy.log.jsonl
    results/TASK/...               evaluate (per policy) + learning curves
    report.md, figures/            the report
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
from softgpt_cli.world import TABLE1, cells, check_pair, get_task


class Pipeline:
    def __init__(self, recipe: Recipe, run_dir: Path, seed: int, device: str):
        self.recipe, self.dir, self.seed, self.device = recipe, run_dir, seed, device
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
        from softgpt_cli.finetune.variants import get_variant
        for v in recipe.run.variants:
            get_variant(v)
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
        return 3 + 2 * len(r.tasks) * len(r.variants) * len(r.seeds)

    # ------------------------------------------------------------ the stages
    def run(self) -> Path:
        r, d = self.recipe, self.dir
        data, graphs = d / "data" / "interaction.h5", d / "data" / "graphs.h5"
        skel = graphs.with_suffix(".skel.pt")
        model = d / "models" / "softgpt.pt"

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

        from softgpt_cli.sim.banks import make_bank
        banks = {}
        for task in r.run.tasks:
            banks[task] = d / "goals" / f"{task}.h5"
            self.stage(f"goals/{task}", {"recipe": r.section_hash("sim", "goals"), "seed": self.seed}, [],
                       [banks[task]], lambda t=task: make_bank(banks[t], t, r, self.seed, self.device,
                                                               envs=self.envs))

        from softgpt_cli.finetune.run import finetune
        policies = []
        for task in r.run.tasks:
            for variant in r.run.variants:
                for s in r.run.seeds:
                    out = d / "finetune" / task / variant / f"seed{s}" / "policy.pt"
                    policies.append((task, variant, s, out))
                    self.stage(f"finetune/{task}/{variant}/seed{s}",
                               {"recipe": r.section_hash("sim", "finetune"), "variant": variant},
                               [model, skel, banks[task]], [out],
                               lambda t=task, v=variant, s=s, o=out: finetune(
                                   t, v, model, skel, o, r, s, self.device, goals=banks[t], envs=self.envs))

        from softgpt_cli.evaluate.run import evaluate
        results = {}
        for task, variant, s, pol in policies:
            out = d / "results" / task / f"{variant}_seed{s}"
            first = (variant, s) == (r.run.variants[0], r.run.seeds[0])
            self.stage(f"evaluate/{task}/{variant}/seed{s}", {"recipe": r.section_hash("sim", "evaluate"),
                                                              "references": first},
                       [pol, banks[task]], [out / f"{task}.json"],
                       lambda t=task, p=pol, o=out, f=first: evaluate(t, p, o, r, self.seed, self.device,
                                                                      references=f, goals=banks[t],
                                                                      envs=self.envs))
            results[(task, variant, s)] = json.loads((out / f"{task}.json").read_text())

        from softgpt_cli.pipeline.report import write_report
        report = d / "report.md"
        t0 = time.perf_counter()
        write_report(report, self, data, graphs, model, results)
        log(f"report: {report} ({time.perf_counter() - t0:.1f} s)")
        return report

    def explore_jobs(self):
        from softgpt_cli.explore.run import Job
        r = self.recipe
        chosen = [_cell(c) for c in r.run.cells] if r.run.cells else cells()
        if r.run.explore_samples < 0:  # Table 1's counts x explore.scale
            return [Job(t, s, max(1, round(TABLE1[(t, s)] * r.explore.scale)), 0) for t, s in chosen]
        return [Job(t, s, r.run.explore_samples, r.explore.episodes) for t, s in chosen]


def _cell(text: str) -> tuple[str, str]:
    """A run.cells entry 'tool/shape', checked against Table 1."""
    parts = text.split("/")
    if len(parts) != 2:
        raise UserError(f"run.cells entry {text!r} is not 'tool/shape', e.g. 'knife/ball'")
    check_pair(*parts)
    return parts[0], parts[1]
