"""``softgpt plan`` (issue #38): a short planned episode beside the references, the persistence
control, an imported shape, and bad inputs refused in one line (tiny untrained models)."""
from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import finetune_inputs, one_error, run_cli as run, set_options

SETS = ("sim.n_particles=300", "sim.lqt_points=2", "sim.surface_points=128", "sim.horizon=8",
        "goals.train=10", "goals.test=2", "plan.samples=8", "plan.iterations=2", "plan.elites=4", "plan.horizon=3",
        "finetune.threads=1")


def sets(extra=SETS):
    return set_options(extra)


@pytest.fixture(scope="module")
def plan_inputs(tmp_path_factory):
    """(softgpt.pt, goals folder with a cutting bank) at tiny sizes."""
    d = tmp_path_factory.mktemp("plan")
    model, skel, _ = finetune_inputs(d, SETS)
    res = run("make-goals", "--task", "cutting", "-o", d / "goals", "--envs", 1, "--quiet", *sets())
    assert res.exit_code == 0, res.output
    return model, skel, d / "goals"


def test_one_short_planned_episode_beside_the_references(plan_inputs, tmp_path):
    model, skel, goals = plan_inputs
    res = run("plan", "--task", "cutting", "--model", model, "--skeleton-model", skel, "--goals", goals / "cutting.h5",
              "--episodes", 1, "--envs", 1, "-o", tmp_path, "--quiet", *sets())
    assert res.exit_code == 0, res.output
    import json
    summary = json.loads((tmp_path / "cutting.json").read_text())
    assert set(summary["results"]) == {"planner", "oracle", "default", "random", "ceiling", "prior"}  # the reader's
    p = summary["plan"]
    assert p["model"] == "SoftGPT" and p["real_steps"] == 8 and p["seconds_per_step"] > 0
    assert [r["imagined_steps"] for r in p["per_step"]] == [3, 3, 3, 3, 3, 3, 2, 1]  # cut at the episode's end
    assert p["one_step_distance_error"]["pairs"] == 7
    assert all(np.isfinite(r["predicted_end"]) and r["predicted_end"] >= 0 for r in p["per_step"])
    assert (tmp_path / "cutting.h5").exists() and (tmp_path / "cutting_goals.png").exists()


def test_planning_with_persistence_acts_the_default_program(plan_inputs, tmp_path):
    """A model that predicts no change scores every sample alike: the planner keeps its start, the
    default program, and reaches exactly what the default program reaches."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.plan.run import plan
    model, skel, goals = plan_inputs
    summary = plan("cutting", tmp_path, load_recipe(None, SETS), 0, "cpu", model="persistence",
                   goals=goals / "cutting.h5", episodes=2, skeleton=skel)
    res = summary["results"]
    assert summary["plan"]["model"] == "persistence"
    assert res["planner"]["per_episode"]["norm_inc_iou"] == res["default"]["per_episode"]["norm_inc_iou"]
    assert res["planner"]["per_episode"]["return"] == res["default"]["per_episode"]["return"]


def test_plan_toward_an_imported_shape(plan_inputs, tmp_path):
    model, skel, goals = plan_inputs
    cube = tmp_path / "cube.obj"
    v = [(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    faces = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    cube.write_text("".join(f"v {x} {y} {z * 0.5}\n" for x, y, z in v) +
                    "".join(f"f {a} {b} {c}\nf {a} {c} {d}\n" for a, b, c, d in faces))
    res = run("plan", "--task", "cutting", "--model", model, "--skeleton-model", skel, "--goals", goals / "cutting.h5",
              "--goal", cube, "--envs", 1, "-o", tmp_path / "out", "--quiet", *sets())
    assert res.exit_code == 0, res.output
    import json
    summary = json.loads((tmp_path / "out" / "cutting.json").read_text())
    assert summary["goals"] == ["test/2 (cube.obj)"] and "oracle" not in summary["results"]  # no program
    assert set(summary["absent"]) == {"oracle", "ceiling"}
    assert summary["plan"]["real_steps"] == 8


def test_bad_inputs_are_refused_in_one_line(plan_inputs, tmp_path):
    model, skel, goals = plan_inputs
    bank = goals / "cutting.h5"
    out = tmp_path / "out"
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    base = ("plan", "--task", "cutting", "--model", model, "--skeleton-model", skel, "--envs", 1, "-o", out, "--quiet")
    one_error(run(*base, "--goals", bank, "--goal", empty, *sets()), out, "is empty")
    one_error(run(*base, "--goals", bank, "--goal", tmp_path / "none.obj", *sets()), out, "does not exist")
    one_error(run(*base, "--goals", bank, *sets((*SETS, "sim.n_particles=400"))), out, "other sim settings")
    one_error(run(*base, "--goals", bank, *sets((*SETS, "plan.horizon=9"))), out, "longer than the episode")
    one_error(run(*base, "--goals", bank, *sets((*SETS, "plan.samples=0"))), out, "plan.samples")
    one_error(run(*base, "--goals", bank, *sets((*SETS, "plan.elites=9"))), out, "plan.elites")
    one_error(run(*base[:4], tmp_path / "none.pt", *base[5:], "--goals", bank, *sets()), out, "does not exist")
    one_error(run(*base, "--goals", tmp_path / "none.h5", *sets()), out, "does not exist")


def test_planning_seeded_by_a_policy_at_margin_one_acts_as_the_policy(plan_inputs, tmp_path):
    """seed_margin = 1: no refit is predicted better than the policy by all of its distance, so the
    planner acts as the policy alone on every step; at 0 it acts on the refit where it is predicted better."""
    model, skel, goals = plan_inputs
    pol = tmp_path / "p.pt"
    res = run("finetune", "--task", "cutting", "--variant", "sac", "--model", model, "--skeleton-model", skel,
              "--goals", goals / "cutting.h5", "--episodes", 1, "--envs", 1, "-o", pol, "--quiet", *sets())
    assert res.exit_code == 0, res.output
    import json
    for margin in (1, 0):
        out = tmp_path / f"m{margin}"
        res = run("plan", "--task", "cutting", "--model", model, "--skeleton-model", skel, "--goals",
                  goals / "cutting.h5", "--policy", pol, "--episodes", 1, "--envs", 1, "-o", out, "--quiet",
                  *sets((*SETS, f"plan.seed_margin={margin}", "plan.margin=fixed")))
        assert res.exit_code == 0, res.output
        summary = json.loads((out / "cutting.json").read_text())
        r, p = summary["results"], summary["plan"]
        assert {"planner", "policy"} <= set(r)
        if margin == 1:
            assert p["kept_policy_share"] == 1.0
            assert all(s["predicted_end"] == s["predicted_start"] for s in p["per_step"])
            assert r["planner"]["per_episode"]["norm_inc_iou"] == r["policy"]["per_episode"]["norm_inc_iou"]
        else:
            kept = [s["kept_start"] for s in p["per_step"]]
            assert kept == [not s["predicted_end"] < s["predicted_start"] for s in p["per_step"]]


def test_references_alone_are_on_the_recipes_prior(plan_inputs, tmp_path):
    """With no policy, the ceiling is on the recipe's prior: on the goal reader's program (the default)
    the reader is fitted on the bank's training goals as finetune fits it, and "prior" (the read
    program alone) is reported; on the default program neither reads the goal."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.evaluate.run import evaluate
    _, _, goals = plan_inputs
    read = evaluate("cutting", None, tmp_path / "r", load_recipe(None, SETS), 0, "cpu", 2, goals=goals / "cutting.h5")
    assert read["ceiling_prior"] == "reader" and set(read["results"]) == {"oracle", "default", "random", "ceiling",
                                                                          "prior"}
    plain = evaluate("cutting", None, tmp_path / "d", load_recipe(None, (*SETS, "finetune.prior=default")), 0, "cpu",
                     2, goals=goals / "cutting.h5")
    assert plain["ceiling_prior"] == "default" and "prior" not in plain["results"]
    assert read["results"]["oracle"] == plain["results"]["oracle"]  # the same seeded episodes


def test_references_on_a_bank_too_small_to_read_fall_back_to_the_default_program(tmp_path):
    """A bank of fewer training goals than the reader needs still gets its references: the ceiling is
    then on the default program, with one warning, and the summary says which prior it is on."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.evaluate.run import evaluate
    small = (*SETS[:4], "goals.train=2", "goals.test=1")
    res = run("make-goals", "--task", "cutting", "-o", tmp_path / "g", "--envs", 1, "--quiet", *sets(small))
    assert res.exit_code == 0, res.output
    out = evaluate("cutting", None, tmp_path / "r", load_recipe(None, small), 0, "cpu", 1,
                   goals=tmp_path / "g" / "cutting.h5")
    assert out["ceiling_prior"] == "default" and "prior" not in out["results"] and "ceiling" in out["results"]
