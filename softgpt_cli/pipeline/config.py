"""Whole-pipeline settings (``softgpt run``)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RunConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "seeds": "[0, inf)", "explore_samples": "[-1, inf)", "envs": "[0, 1024]", "demos": "[1, 1000]",
    }
    tasks: tuple[str, ...] = ("rolling",)
    """Tasks to finetune and evaluate."""
    variants: tuple[str, ...] = ("sac", "s", "sr", "full")
    """Finetune variants to compare; with run.demos also "bc", behaviour cloning on the demonstrations
    alone (no real episode)."""
    seeds: tuple[int, ...] = (0,)
    """Finetune seeds per variant."""
    cells: tuple[str, ...] = ()
    """Table 1 cells to explore as 'tool/shape' (empty: every cell)."""
    explore_samples: int = 0
    """Contact samples per cell (0: use explore.episodes; -1: Table 1's counts x explore.scale)."""
    data: bool = True
    """Run the data stages (explore, skeletonise, pretrain); false: a study that only finetunes and
    evaluates, thinking with run.world_model."""
    parts: str = ""
    """A folder (e.g. docs/results/cpu-study/parts) that keeps each finished part's small results
    (TASK/VARIANT/seedS/: learning log, evaluation, timings; TASK/references/seedS/), to commit: a
    part found there made with the same settings is not run again, and the report is built from
    them all (beside the folder). "": none, everything stays in the run folder."""
    world_model: str = ""
    """The SoftGPT the finetune stages think with: "" the one this run pre-trains, "shipped" the one
    in models/ (with its own skeleton model), or a path to a checkpoint. The run's own explore,
    skeletonise and pretrain stages run either way."""
    levers: tuple[str, ...] = ()
    """Recipes of levers on this study's thinking (issue #28 item 5: the same study with one
    finetune setting changed, e.g. recipes/cpu-study-gate.toml) whose committed run.parts the
    report sets beside this recipe's, one to one on the same task, variant and seeds."""
    demos: tuple[int, ...] = ()
    """A demos study (issue #37): for each task and seed, the scripted demonstrator's first K
    demonstrations of that seed (softgpt demos make -n K --seed S) for each K here, and each variant
    learns from each file (finetune.demos), one part per K named VARIANT+Kdemos. (): none."""
    beside: str = ""
    """With run.demos: a committed parts folder of the same tasks without demonstrations (e.g.
    docs/results/cpu-study/parts) whose sac and full rows the report sets beside ("": none)."""
    planner: bool = False
    """Also run the zero-shot planner (softgpt plan, the recipe's [plan] settings, with the world model
    the finetunes think with and its goal head) on each seed's test goals: one more part per task and
    seed, "planner", whose row the report sets beside the references' (issue #45 item 4)."""
    envs: int = 0
    """Scenes simulated in parallel by explore, make-goals, finetune and evaluate (--envs; 0: the
    number of cores). The results do not depend on it, so it is not part of any stage's key."""
