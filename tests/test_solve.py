"""softgpt solve: trajectory optimisation on the simulator, scored beside the references, resumable."""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tests.helpers import run_cli, set_options

SETS = ("sim.n_particles=300", "sim.lqt_points=2", "sim.surface_points=64", "sim.horizon=8",
        "goals.train=1", "goals.test=2", "solve.method=cem", "solve.iterations=2", "solve.samples=4",
        "solve.elites=2")
STAR = Path(__file__).parents[1] / "datasets" / "shapes" / "star.obj"


@pytest.fixture(scope="module")
def bank(tmp_path_factory):
    d = tmp_path_factory.mktemp("solve-goals")
    res = run_cli("make-goals", "--task", "cutting", "--source", "perturbed", "-o", d, "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    return d / "cutting.h5"


@pytest.fixture(scope="module")
def solved(bank, tmp_path_factory):
    out = tmp_path_factory.mktemp("solve")
    res = run_cli("solve", "--task", "cutting", "--goals", bank, "-o", out, "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    return out, json.loads((out / "cutting.json").read_text())


def test_the_solver_is_scored_beside_the_references_and_never_below_its_start(solved):
    out, summary = solved
    res = summary["results"]
    assert {"solver", "oracle", "default", "random"} <= set(res)
    assert res["oracle"]["mean"]["norm_inc_iou"] > 0.999  # perturbed goals: the replay of their own actions
    solver, default = (np.array(res[k]["per_episode"]["norm_inc_iou"]) for k in ("solver", "default"))
    assert (solver >= default - 1e-6).all()  # CEM's first generation holds the start (the default program)
    assert solver.mean() > default.mean() + 0.01  # and it finds better sequences
    section = summary["solve"]
    assert section["episodes_per_goal"] == 2 * 4 and section["config"]["method"] == "cem"
    assert section["config"]["init"] == "default"  # solve.init "auto" on a bank of 1 training goal: the program
    for label, goal in section["goals"].items():
        assert np.asarray(goal["actions"]).shape == (8, 3) and np.abs(goal["actions"]).max() <= 1
        assert [h["episodes"] for h in goal["history"]] == [4, 8]
        assert goal["history"][-1]["best"] == pytest.approx(solver[summary["goals"].index(label)], abs=1e-5)


def test_auto_init_starts_from_the_reader_where_the_bank_can_fit_it():
    """solve.init "auto": the goal reader's program where the bank holds the reader's cross-validation's training
    goals, with CEM's narrow spread around it; else the default program with the wide one."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.reader import MIN_GOALS
    from softgpt_cli.solve.solutions import resolved

    class Bank:
        path = "bank.h5"

        def __init__(self, n):
            self.n = n

        def split(self, name):
            return [None] * self.n if name == "train" else []
    recipe = load_recipe(None)
    assert recipe.solve.init == "auto"
    fits, short = resolved(recipe, Bank(MIN_GOALS)).solve, resolved(recipe, Bank(MIN_GOALS - 1)).solve
    assert (fits.init, fits.first_spread()) == ("reader", recipe.solve.noise)
    assert (short.init, short.first_spread()) == ("default", recipe.solve.default_noise)
    assert recipe.solve.noise < recipe.solve.default_noise
    chosen = load_recipe(None, ["solve.init=plan", "solve.spread=fixed"])
    assert resolved(chosen, Bank(0)) is chosen  # an init and spread given are kept
    auto = load_recipe(None)  # spread "auto": measured where every held-out fold leaves a reader a fit
    assert auto.solve.spread == "auto"
    assert resolved(auto, Bank(13)).solve.spread == "measured"  # 13 - 3 held out = MIN_GOALS
    assert [resolved(auto, Bank(n)).solve.spread for n in (12, MIN_GOALS, 0)] == ["fixed"] * 3
    assert resolved(load_recipe(None, ["solve.spread=auto", "solve.init=plan"]), Bank(96)).solve.spread == "fixed"


def test_a_measured_spread_is_the_starts_error_on_the_training_goals(tmp_path):
    """solve.spread = "measured": CEM's first spread per action entry is the RMS of the start's error against the
    training goals' own actions; the default program's exactly, the goal reader's held out fold by fold, and
    on program goals (which the reader reads) narrower than the default program's."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.sim.goals import read_bank
    from softgpt_cli.sim.programs import program_table
    from softgpt_cli.solve.solutions import first_spread
    sets = [*SETS[:4], "goals.train=13", "goals.test=1"]  # 13: each fold's reader is fitted on 10
    res = run_cli("make-goals", "--task", "cutting", "--source", "program", "-o", tmp_path, "--quiet",
                  *set_options(sets))
    assert res.exit_code == 0, res.output

    def spread(init, how="measured"):
        recipe = load_recipe(None, [*sets, f"solve.init={init}", f"solve.spread={how}"])
        return recipe, first_spread("cutting", recipe, read_bank(tmp_path / "cutting.h5", "cutting", recipe.sim), 0)
    recipe, default = spread("default")
    bank = read_bank(tmp_path / "cutting.h5", "cutting", recipe.sim)
    truth = []
    for g in bank.split("train"):
        acts = np.asarray(g.oracle_actions("cutting", recipe.sim), np.float32)
        truth.append(np.concatenate([acts, np.zeros((8 - len(acts), 3), np.float32)]))
    error = program_table("cutting", recipe.sim) - np.stack(truth)
    np.testing.assert_allclose(default, np.maximum(np.sqrt((error ** 2).mean(0)), recipe.solve.min_noise), atol=1e-6)
    assert default.max() > 0.2  # the goals' programs differ from the default one
    _, read = spread("reader")
    assert read.shape == (8, 3) and read.min() >= recipe.solve.min_noise
    assert read.mean() < default.mean() and read.max() < default.max()
    assert spread("reader", "fixed")[1] == recipe.solve.noise


class _Quadratic:
    """Scenes stand-in: an episode's final score is minus the mean squared distance of its actions to
    ``target``; ``scores`` holds each generation's."""

    def __init__(self, target: np.ndarray):
        self.target, self.scores = target, []

    def run(self, runs) -> None:
        T = len(self.target)
        self.scores.append([])
        for r in runs:
            acts = np.stack([r.policy(None, t) for t in range(T)])
            score = -float(np.mean((acts - self.target) ** 2))
            r.rows, r.result = [None] * (T + 1), (lambda s=score: {"norm_inc_iou": np.array([0.0, s])})
            self.scores[-1].append(score)


@pytest.mark.parametrize("keep", [0, 4])
def test_cem_keeps_the_best_so_far_in_the_elites_at_no_extra_episode(keep):
    from softgpt_cli.solve.cem import cem
    from softgpt_cli.solve.config import SolveConfig
    cfg = SolveConfig(iterations=6, samples=8, elites=4, keep=keep, min_noise=0.01)
    target, start = np.full((8, 3), 0.5), np.zeros((8, 3), np.float32)
    scenes = _Quadratic(target)
    found = cem(scenes, SimpleNamespace(seed=0), start, cfg, np.random.default_rng(0), 0.3)
    hist = found["history"]
    assert found["episodes"] == hist[-1]["episodes"] == 6 * 8  # kept sequences are not simulated again
    assert len(scenes.scores) == 6 and all(len(g) == 8 for g in scenes.scores)
    assert found["score"] == max(map(max, scenes.scores)) >= -0.25  # the best draw; never below the start
    assert np.isclose(found["score"], -np.mean((found["actions"] - target) ** 2), atol=1e-6)
    for i, h in enumerate(hist):  # the elites: the generation's own best, or with keep = elites the best so far
        pool = scenes.scores[i] if keep == 0 else sum(scenes.scores[:i + 1], [])
        assert np.isclose(h["elites"], np.mean(sorted(pool)[-cfg.elites:])), (i, h)


def test_a_rerun_continues_from_the_goals_already_solved(solved, bank):
    out, summary = solved
    files = sorted((out / "solve").glob("*.json"))
    assert len(files) == 2
    stamps = [f.stat().st_mtime_ns for f in files]
    res = run_cli("solve", "--task", "cutting", "--goals", bank, "-o", out, "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    assert [f.stat().st_mtime_ns for f in files] == stamps  # nothing optimised again
    again = json.loads((out / "cutting.json").read_text())
    assert again["results"]["solver"]["per_episode"] == summary["results"]["solver"]["per_episode"]


@pytest.mark.parametrize("args, match", [
    (("--set", "solve.method=newton"), "solve.method must be one of adam, cem"),
    (("--set", "solve.elites=9"), "solve.elites = 9 is more than solve.samples = 4"),
    (("--set", "solve.lr=0"), "solve.lr"),
    (("--episodes", "0"), "--episodes must be at least 1"),
    (("--set", "solve.spread=wide"), "solve.spread must be one of auto, fixed, measured"),
    (("--set", "solve.keep=3"), "solve.keep = 3 is more than solve.elites = 2"),
])
def test_bad_settings_are_one_line_and_exit_2(bank, tmp_path, args, match):
    res = run_cli("solve", "--task", "cutting", "--goals", bank, "-o", tmp_path / "out", *set_options(SETS), *args)
    assert res.exit_code == 2 and match in res.output
    assert not (tmp_path / "out").exists()


def test_solver_demonstrations_replay_the_solutions(bank, tmp_path):
    """demos make --source solver: each training goal's solution, replayed from the goal's start."""
    from softgpt_cli.demos.record import read_demos
    from softgpt_cli.sim.config import SimConfig
    out = tmp_path / "demos.h5"
    res = run_cli("demos", "make", "--task", "cutting", "-n", "1", "--source", "solver", "--goals", bank, "-o", out,
                  "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    (demo,) = read_demos(out, "cutting", SimConfig(n_particles=300, lqt_points=2, surface_points=64, horizon=8))
    assert demo["source"]["kind"] == "solver" and demo["source"]["goal"] == "train/0"
    (found,) = [json.loads(p.read_text()) for p in (tmp_path / "demos.h5.solve").glob("*.json")]
    np.testing.assert_allclose(demo["action"], np.asarray(found["actions"], np.float32), atol=1e-6)


def test_adam_through_the_twin_improves_on_its_start_and_its_score_is_the_replays(bank, tmp_path):
    """solve.method = adam: each iterate is simulated in the twin and scored; the best is kept, and its
    replay in the engine scores what the twin said (the twin gives the engine's particles)."""
    out = tmp_path / "adam"
    res = run_cli("solve", "--task", "cutting", "--goals", bank, "--episodes", "1", "--method", "adam", "-o", out,
                  "--quiet", *set_options(SETS), "--set", "solve.iterations=4")
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "cutting.json").read_text())
    (goal,) = summary["solve"]["goals"].values()
    history = goal["history"]
    assert [h["episodes"] for h in history] == [1, 2, 3, 4] and all(h["grad_norm"] > 0 for h in history)
    assert max(h["score"] for h in history[1:]) > history[0]["score"] + 0.01  # the gradient steps help
    replayed = summary["results"]["solver"]["per_episode"]["norm_inc_iou"][0]
    assert replayed == pytest.approx(goal["score"], abs=5e-3)
    assert replayed >= summary["results"]["default"]["per_episode"]["norm_inc_iou"][0] - 5e-3


def test_a_polish_refines_cems_best_by_adam_and_keeps_the_better(bank, tmp_path):
    """solve.polish: Adam steps through the twin after CEM's generations, from CEM's best; the result is never
    below CEM's, its replay scores what was found, and the curve holds both stages by simulated episodes."""
    out = tmp_path / "polish"
    res = run_cli("solve", "--task", "cutting", "--goals", bank, "--episodes", "1", "-o", out, "--quiet",
                  *set_options(SETS), "--set", "solve.polish=3")
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "cutting.json").read_text())
    assert summary["solve"]["episodes_per_goal"] == 2 * 4 + 3
    (goal,) = summary["solve"]["goals"].values()
    history = goal["history"]
    assert [h["episodes"] for h in history] == [4, 8, 9, 10, 11]
    assert [h.get("stage") for h in history] == [None, None, "polish", "polish", "polish"]
    assert all(h["grad_norm"] > 0 for h in history[2:])
    cem_best = history[1]["best"]
    assert history[2]["score"] == pytest.approx(cem_best, abs=5e-3)  # Adam starts where CEM ended (in the twin)
    assert goal["score"] >= cem_best and goal["polish_gain"] == pytest.approx(history[-1]["best"] - cem_best, abs=1e-5)
    replayed = summary["results"]["solver"]["per_episode"]["norm_inc_iou"][0]
    assert replayed == pytest.approx(goal["score"], abs=5e-3)


@pytest.mark.parametrize("args, match", [
    (("--goals", "BANK"), "--goals goes with --source solver"),
    (("--source", "solver", "--goals", "BANK", "-n", "2"), "holds 1 training goals, fewer than -n 2"),
    (("--source", "solver", "--goals", "missing.h5"), "does not exist"),
])
def test_bad_solver_demonstrations_are_one_line_and_exit_2(bank, tmp_path, args, match):
    args = [str(bank) if a == "BANK" else str(tmp_path / a) if a == "missing.h5" else a for a in args]
    out = tmp_path / "demos.h5"
    res = run_cli("demos", "make", "--task", "cutting", "-o", out, *args, *set_options(SETS))
    assert res.exit_code == 2 and match in res.output
    assert not out.exists()


def test_a_shape_has_the_solver_as_its_reference(bank, tmp_path):
    """solve --goal MESH: the shape joins a copy of the bank as an imported goal, which no program made: no
    oracle, and the solver (from the default program: the copy has 1 training goal) never below that program."""
    out = tmp_path / "star"
    res = run_cli("solve", "--task", "cutting", "--goals", bank, "--goal", STAR, "-o", out,
                  "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "cutting.json").read_text())
    results = summary["results"]
    assert "oracle" not in results and "oracle" in summary["absent"]
    solver, default = (results[k]["per_episode"]["norm_inc_iou"] for k in ("solver", "default"))
    assert len(solver) == 1 and solver[0] >= default[0] - 1e-6
    (goal,) = summary["solve"]["goals"].values()
    assert summary["solve"]["config"]["init"] == "default" and len(goal["history"]) == 2
