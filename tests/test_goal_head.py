"""The goal head (issue #47): the metric's terms of a state, a head that learns them from latents, its
files refused when they are not this model's, and the planner scoring samples with it."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from softgpt_cli.errors import UserError
from softgpt_cli.worldmodel import goal_head as gh
from softgpt_cli.worldmodel.config import GoalHeadConfig
from tests.helpers import finetune_inputs, run_cli as run, set_options

SETS = ("sim.n_particles=300", "sim.lqt_points=2", "sim.surface_points=128", "sim.horizon=8",
        "goals.train=10", "goals.test=2", "plan.samples=8", "plan.iterations=2", "plan.elites=4", "plan.horizon=3",
        "finetune.threads=1", "head.episodes=40", "head.noises=0.0,0.6", "head.steps=200", "head.hidden=32")


def test_terms_are_the_mass_views_and_moments():
    rng = np.random.default_rng(0)
    p = rng.uniform(0.3, 0.5, (2000, 3)).astype(np.float32)
    t = gh.state_terms(p, 32, 8)
    assert t.shape == (3 * 64 + gh.MOMENTS,)
    assert np.allclose(t[:192].reshape(3, 64).mean(1), 1.0, atol=1e-4)  # each view: the mass's share x g^2
    moved = gh.state_terms(p + np.float32([0.1, 0, 0]), 32, 8)
    assert np.allclose(moved[192:195] - t[192:195], [0.1, 0, 0], atol=1e-5)  # the centroid moved with it
    assert np.allclose(moved[195:], t[195:], atol=1e-6)  # the spread did not
    assert not np.allclose(moved[:64], t[:64])  # the view from above saw it


def _synthetic(rng, n_starts: int, shuffle: bool = False) -> dict:
    """States whose terms are a fixed nonlinear function of their latents (learnable), or shuffled."""
    E, F, L, D = n_starts * 2, 3, 24, 3 * 4 + gh.MOMENTS
    eps = rng.normal(size=(E, F, L)).astype(np.float32)
    W = np.random.default_rng(1).normal(size=(L, D)).astype(np.float32) / np.sqrt(L)
    terms = np.tanh(eps @ W).astype(np.float32)
    if shuffle:
        terms = terms.reshape(E * F, D)[rng.permutation(E * F)].reshape(E, F, D)
    return {"start": np.repeat(np.arange(n_starts), 2), "eps": eps, "terms": terms}


@pytest.mark.parametrize("shuffle", [False, True])
def test_the_head_learns_the_terms_and_fails_on_shuffled_ones(shuffle):
    rng = np.random.default_rng(0)
    data = {"a": _synthetic(rng, 200, shuffle)}
    head, fitted = gh.fit(data, GoalHeadConfig(steps=1500, hidden=64, lr=3e-3), seed=0)
    d = data["a"]
    test = np.array([gh.split_of(int(s)) == "test" for s in d["start"]])
    with torch.no_grad():
        pred = head(torch.as_tensor(d["eps"][test].reshape(-1, 24))).numpy()
    r2 = gh._r2(pred, d["terms"][test].reshape(len(pred), -1))
    assert (r2 < 0.2) if shuffle else (r2 > 0.9), r2
    assert fitted["best_step"] >= 1 and len(fitted["curve"]) > 1


def test_the_distance_weighs_views_and_moments_each_in_its_spread():
    head = gh.GoalHead(4, 3 * 4 + gh.MOMENTS, 8, moments_weight=1.0)
    y = torch.cat([torch.randn(500, 12) * 10.0, torch.randn(500, gh.MOMENTS) * 0.01], 1)
    head.set_stats(torch.randn(500, 4), y)
    a, b = torch.zeros(1, 21), torch.zeros(1, 21)
    b[0, :12] = 10.0  # one spread off in every view term
    c = torch.zeros(1, 21)
    c[0, 12:] = 0.01  # one spread off in every moment
    assert torch.allclose(head.distance(a, b), head.distance(a, c), rtol=0.15)


@pytest.fixture(scope="module")
def head_inputs(tmp_path_factory):
    """A tiny model with a goal head fitted beside it on cutting, and a cutting bank."""
    d = tmp_path_factory.mktemp("head")
    model, skel, _ = finetune_inputs(d, SETS)
    res = run("goal-head", "--model", model, "--skeleton-model", skel, "--task", "cutting", "-o", d / "work",
              "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    res = run("make-goals", "--task", "cutting", "-o", d / "goals", "--envs", 1, "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    return model, skel, d


def test_goal_head_writes_its_files_and_card_from_its_own_test_starts(head_inputs):
    model, skel, d = head_inputs
    meta = json.loads((model.parent / gh.HEAD_META).read_text())
    f = meta["figures"]["cutting"]
    assert f["test_starts"] == 3 and f["test_states"] == 3 * 2 * 9  # starts 0-2 of 20, two noises, 9 frames
    assert set(f["ranking"]) == {"head", "skeleton", "both", "terms"}
    assert all(-1 <= v <= 1 for v in f["ranking"].values())
    assert set(f["imagined"]["ranking"]) == {"head", "skeleton", "both"}  # on the model's own imagination
    assert "| cutting | 3 |" in (model.parent / "goal_head.md").read_text()
    head, _ = gh.load_goal_head(model)
    assert head.cells == 8 and head.n_views == 192
    # a rerun reuses the simulated states: no episode is simulated again
    before = (d / "work" / "cutting.npz").stat().st_mtime_ns
    res = run("goal-head", "--model", model, "--skeleton-model", skel, "--task", "cutting", "-o", d / "work",
              "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    assert (d / "work" / "cutting.npz").stat().st_mtime_ns == before


def test_a_head_beside_another_model_or_corrupt_is_refused(head_inputs, tmp_path):
    model, _, _ = head_inputs
    other = tmp_path / "softgpt.pt"
    other.write_bytes(model.read_bytes() + b"\0")
    for name in (gh.HEAD_FILE, gh.HEAD_META):
        shutil.copy(model.parent / name, tmp_path / name)
    with pytest.raises(UserError, match="another SoftGPT"):
        gh.load_goal_head(other)
    (tmp_path / gh.HEAD_FILE).write_bytes(b"not a safetensors file")
    with pytest.raises(UserError, match="not a goal head"):
        gh.load_goal_head(other)
    with pytest.raises(UserError, match="no goal head"):
        gh.load_goal_head(tmp_path / "elsewhere" / "softgpt.pt")


@pytest.mark.parametrize("distance", ["terms", "both"])
def test_the_planner_scores_with_the_head(head_inputs, tmp_path, distance):
    model, skel, d = head_inputs
    res = run("plan", "--task", "cutting", "--model", model, "--skeleton-model", skel, "--goals",
              d / "goals" / "cutting.h5", "--episodes", 1, "--envs", 1, "-o", tmp_path, "--quiet",
              *set_options((*SETS, f"plan.distance={distance}")))
    assert res.exit_code == 0, res.output
    p = json.loads((tmp_path / "cutting.json").read_text())["plan"]
    assert p["config"]["distance"] == distance and p["real_steps"] == 8
    now = [r["distance_now"] for r in p["per_step"]]
    assert all(np.isfinite(now)) and (distance != "both" or abs(now[0] - 1.0) < 1e-5)  # both: the start's units


def test_the_shipped_head_is_the_shipped_models_and_the_card_shows_it():
    from softgpt_cli.worldmodel.shipped import models_dir, shipped_model
    head, meta = gh.load_goal_head(shipped_model())  # refused if it were fitted on another model
    assert meta["grid"] == 32 and set(meta["figures"]) == {"rolling", "cutting", "gathering", "shaping"}
    assert "[goal_head.md](goal_head.md)" in (models_dir() / "README.md").read_text()
    for f in meta["figures"].values():  # on its test starts, beside the skeleton it ranks as well or better
        assert f["ranking"]["both"] >= f["ranking"]["skeleton"] - 0.02


def test_the_error_margin_is_the_heads_measured_error_else_the_fixed_one(head_inputs, tmp_path):
    """plan.margin = "error" (the default) takes the card's end-distance error of the task; with another
    distance, or no error measured for the task, it is the fixed margin (plan.seed_margin)."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.plan.mppi import make_planner
    model, skel, d = head_inputs
    assert load_recipe(None, ()).plan.margin == "error"
    meta = json.loads((model.parent / gh.HEAD_META).read_text())
    err = meta["figures"]["cutting"]["imagined"]["end_error"]
    assert err["pairs"] == 3 * 2 * 2 and err["model"] >= 0 and err["persistence"] >= 0  # 3 starts, 2 x 2 pairs
    planner = make_planner("cutting", load_recipe(None, SETS), model, skeleton=skel)(None)
    assert planner.error == pytest.approx(err["model"])
    for task, sets in (("rolling", SETS), ("cutting", (*SETS, "plan.distance=skeleton")),
                       ("cutting", (*SETS, "plan.margin=fixed"))):
        assert make_planner(task, load_recipe(None, sets), model, skeleton=skel)(None).error is None


def test_bad_goal_head_and_plan_inputs_are_refused_in_one_line(tmp_path):
    from tests.helpers import one_error
    out = tmp_path / "out"
    for args, msg in ((("goal-head", "--task", "kneading"), "unknown task 'kneading'"),
                      (("goal-head", "--model", tmp_path / "none.pt"), "does not exist"),
                      (("goal-head", "--set", "head.cells=0"), "head.cells"),
                      (("plan", "--task", "rolling", "--set", "plan.distance=euclid"), "plan.distance must be one of"),
                      (("plan", "--task", "rolling", "--set", "plan.margin=huge"), "plan.margin must be one of")):
        one_error(run(*args, "-o", out), out, msg)
