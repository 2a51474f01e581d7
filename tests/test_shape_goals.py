"""Goals from shape files (make-goals --from), evaluated on and filmed (evaluate --imported --video, dataset show).

Tolerances, at the cpu preset's grid (32^3) and 1,500 particles: the filled volume is within 1% of
the solid's (2% for the polygonal torus against the smooth one), and the mass grid differs from that of
particles drawn in the exact solid (same size and place) by at most 1.25 x what two such draws differ
by (about 0.17-0.20 of the mass, relative L1: sampling noise at this size).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import one_error, run_cli as run, set_options

N, GRID, FLOOR = 1500, 32, 3 / 32
SETS = ("sim.n_particles=300", "sim.lqt_points=2", "sim.surface_points=64", "sim.horizon=8",
        "goals.train=10", "goals.test=1")  # the goal reader is fitted on 10 or more


def write_obj(path: Path, V, F) -> Path:
    path.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in V)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F))
    return path


def cube(drop: int = 0):
    """The unit cube [0, 1]^3 (12 outward triangles; ``drop`` of them left out: a hole)."""
    V = [[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    F = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6], [0, 2, 6],
         [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return V, F[drop:]


def torus(R: float = 1.0, r: float = 0.4, n: int = 64, m: int = 32):
    """A torus about the y axis, ring radius R, tube radius r."""
    u, v = np.meshgrid(np.arange(n) * 2 * np.pi / n, np.arange(m) * 2 * np.pi / m, indexing="ij")
    V = np.stack([(R + r * np.cos(v)) * np.cos(u), r * np.sin(v), (R + r * np.cos(v)) * np.sin(u)], -1).reshape(-1, 3)
    F = []
    for i in range(n):
        for j in range(m):
            a, b, c, d = i * m + j, ((i + 1) % n) * m + j, ((i + 1) % n) * m + (j + 1) % m, i * m + (j + 1) % m
            F += [[a, c, b], [a, d, c]]
    return V, F


def in_cube(p):
    return np.all((p >= 0) & (p <= 1), 1)


def in_torus(p, R=1.0, r=0.4):
    return (np.hypot(p[:, 0], p[:, 2]) - R) ** 2 + p[:, 1] ** 2 <= r ** 2


def imported(path: Path, align: bool = False, volume: float = 0.004, seed: int = 0):
    from softgpt_cli.sim.shape_files import fill, normalise, read_solid
    solid = read_solid(path)
    points, vol = fill(solid, N, np.random.default_rng(seed), str(path))
    x, record = normalise(points, vol, volume, (0.5, 0.5), FLOOR, align)
    return solid, x, record


def exact_draws(inside, lo, hi, record, k: int = 2):
    """``k`` sets of N particles drawn in the exact solid, normalised as the import was."""
    rng = np.random.default_rng(7)
    p = lo + rng.random((40 * N, 3)) * (np.asarray(hi) - lo)
    p = p[inside(p)][: k * N] @ np.asarray(record["rotation"]).T * record["scale"] + record["translation"]
    return [p[i * N:(i + 1) * N] for i in range(k)]


@pytest.mark.parametrize("shape,inside,volume,tol,box", [
    (cube(), in_cube, 1.0, 0.01, (1.0, 1.0, 1.0)),
    (torus(), in_torus, 2 * np.pi ** 2 * 1.0 * 0.4 ** 2, 0.02, (2.8, 0.8, 2.8)),
])
def test_obj_solids_fill_to_their_volume_and_shape(shape, inside, volume, tol, box, tmp_path):
    from softgpt_cli.sim.metrics import mass_grid
    _, x, record = imported(write_obj(tmp_path / "s.obj", *shape))
    assert abs(record["source_volume"] / volume - 1) < tol
    assert x.shape == (N, 3) and abs(x[:, 1].min() - FLOOR) < 1e-6  # on the floor
    lo, hi = x.min(0), x.max(0)
    np.testing.assert_allclose([(lo[0] + hi[0]) / 2, (lo[2] + hi[2]) / 2], [0.5, 0.5], atol=1e-6)  # at the centre
    a, b = exact_draws(inside, np.array([-1.5, -1.5, -1.5]), np.array([1.5, 1.5, 1.5]), record)
    assert inside((x - record["translation"]) / record["scale"]).mean() > 0.99  # the particles fill the solid
    np.testing.assert_allclose((hi - lo) / record["scale"], box, rtol=0.04)  # scaled alike (less a spacing)
    m, ma, mb = (mass_grid(p, GRID) for p in (x, a, b))
    noise = np.abs(ma - mb).sum() / ma.sum()
    assert np.abs(m - ma).sum() / ma.sum() < 1.25 * noise


@pytest.mark.parametrize("suffix", [".xyz", ".pcd", ".ply"])
def test_a_point_cloud_sampled_from_a_sphere_imports_to_a_sphere(suffix, tmp_path):
    import open3d as o3d
    d = np.random.default_rng(0).normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    path = tmp_path / f"ball{suffix}"
    o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(0.5 * d + [2, 3, 4])))
    solid, x, record = imported(path)
    assert solid.kind == "point cloud" and "Poisson" in solid.fill
    assert abs(record["source_volume"] / (4 / 3 * np.pi * 0.5 ** 3) - 1) < 0.02
    r = np.cbrt(3 * 0.004 / (4 * np.pi))
    centre = (x.min(0) + x.max(0)) / 2
    np.testing.assert_allclose(centre, [0.5, FLOOR + r, 0.5], atol=0.05 * r)  # on the floor at the centre
    dist = np.linalg.norm(x - centre, axis=1)
    assert dist.max() < 1.03 * r  # a ball of the dough's volume...
    assert abs((dist ** 3).mean() / r ** 3 - 0.5) < 0.03  # ...filled uniformly (E[(d/r)^3] = 1/2)


@pytest.mark.parametrize("suffix", [".stl", ".ply"])
def test_stl_and_ply_meshes_read_as_the_obj_does(suffix, tmp_path):
    import open3d as o3d
    mesh = o3d.io.read_triangle_mesh(str(write_obj(tmp_path / "cube.obj", *cube())))
    mesh.compute_triangle_normals()  # STL stores them
    o3d.io.write_triangle_mesh(str(tmp_path / f"cube{suffix}"), mesh)
    solid, x, record = imported(tmp_path / f"cube{suffix}")
    assert solid.kind == "mesh" and abs(record["source_volume"] - 1) < 0.01


def test_align_lays_the_longest_axis_along_x_and_the_shortest_up(tmp_path):
    V = np.array(cube()[0], float) * [0.2, 1.0, 0.5]  # standing: long along y
    _, kept, _ = imported(write_obj(tmp_path / "slab.obj", V, cube()[1]), volume=0.002)
    _, laid, record = imported(tmp_path / "slab.obj", align=True, volume=0.002)
    size = lambda p: p.max(0) - p.min(0)  # noqa: E731
    assert np.argmax(size(kept)) == 1
    assert np.argsort(size(laid)).tolist() == [1, 2, 0] and record["align"]
    assert abs(np.linalg.det(np.asarray(record["rotation"])) - 1) < 1e-6


# ---------------------------------------------------------------- the command, end to end
def sets(extra=SETS):
    return set_options(extra)


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    d = tmp_path_factory.mktemp("shapes")
    return {"cube": write_obj(d / "cube.obj", *cube()), "torus": write_obj(d / "torus.obj", *torus())}


def test_make_goals_from_adds_test_goals_once_with_their_source(shapes, tmp_path):
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.sim.goals import goal_points, make_task_env, read_bank
    from softgpt_cli.sim.config import SimConfig

    res = run("make-goals", "--task", "rolling", "--from", shapes["cube"], "-o", tmp_path, *sets())
    assert res.exit_code == 0, res.output
    bank = read_bank(tmp_path / "rolling.h5", "rolling")
    (goal,) = [g for g in bank.goals if g.imported]
    assert (goal.split, goal.index, goal.params) == ("test", 1, {})  # after the program's test goal
    assert goal.source["file"] == "cube.obj" and goal.source["sha256"] == fmt.file_sha256(shapes["cube"])
    assert goal.source["kind"] == "mesh" and goal.source["normalisation"]["align"] is False
    parents = json.loads(fmt.open_dataset(tmp_path / "rolling.h5").attrs["parents"])
    assert parents == [{"path": str(shapes["cube"]), "sha256": goal.source["sha256"]}]
    assert fmt.validate(tmp_path / "rolling.h5") == []
    program = [(g.split, g.index, g.seed) for g in bank.goals if not g.imported]
    assert run("make-goals", "--task", "rolling", "--from", shapes["cube"], "--from", shapes["torus"],
               "-o", tmp_path, *sets()).exit_code == 0
    again = read_bank(tmp_path / "rolling.h5", "rolling")
    assert [g.source["file"] for g in again.goals if g.imported] == ["cube.obj", "torus.obj"]  # the cube once
    assert [(g.split, g.index, g.seed) for g in again.goals if not g.imported] == program  # nothing lost
    sim = SimConfig(n_particles=300, lqt_points=2, surface_points=64, horizon=8)
    assert goal_points(goal, sim).shape == (64, 3)
    env = make_task_env("rolling", sim, goals=tmp_path / "rolling.h5", split="test")
    obs, info = env.reset(seed=0, options={"goal": goal})
    np.testing.assert_array_equal(env.particles(), goal.initial_particles)  # its start, settled
    _, reward, *_ = env.step(np.zeros(3, np.float32))
    assert np.isfinite(reward) and 0 < info["iou"] < goal.target.self_iou
    env.close()




@pytest.mark.parametrize("name,content,match", [
    ("empty.obj", "", "is empty"),
    ("junk.obj", "not a mesh\n", "holds no triangles or points"),
    ("open.obj", cube(drop=1), "not closed and manifold"),
    ("flat.obj", ([[0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1]], [[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]),
     "no volume"),  # a closed tetrahedron with its four corners in one plane
    ("flat.xyz", "0 0 0\n1 0 0\n0 0 1\n1 0 1\n" * 30, "no volume"),
    ("rod.obj", (np.array(cube()[0]) * [1.0, 0.02, 0.02], cube()[1]), "does not fit the tool's workspace"),
    ("tower.obj", (np.array(cube()[0]) * [0.05, 1.0, 0.05], cube()[1]), "--align"),
    ("shape.dxf", "0\nSECTION\n", "not a shape file softgpt reads"),
    ("missing.obj", None, "does not exist"),
])
def test_bad_shapes_are_one_line_exit_2_and_write_nothing(name, content, match, tmp_path):
    path = tmp_path / name
    if isinstance(content, str):
        path.write_text(content)
    elif content is not None:
        write_obj(path, *content)
    out = tmp_path / "goals"
    one_error(run("make-goals", "--task", "rolling", "--from", path, "-o", out, *sets()), out, match)


def test_unknown_task_and_misused_options_are_one_line_exit_2(shapes, tmp_path):
    out = tmp_path / "goals"
    one_error(run("make-goals", "--task", "baking", "--from", shapes["cube"], "-o", out), out, "unknown task 'baking'")
    one_error(run("make-goals", "--from", shapes["cube"], "-o", out), out, "give --task")
    one_error(run("make-goals", "--task", "rolling", "--align", "-o", out), out, "--align goes with --from")


def test_a_bank_of_other_sim_settings_is_refused_and_kept(shapes, tmp_path):
    assert run("make-goals", "--task", "rolling", "--from", shapes["cube"], "-o", tmp_path, *sets()).exit_code == 0
    before = (tmp_path / "rolling.h5").read_bytes()
    res = run("make-goals", "--task", "rolling", "--from", shapes["torus"], "-o", tmp_path,
              *sets((*SETS, "sim.E=6000")))
    assert res.exit_code == 2 and "other settings (sim)" in res.output
    assert (tmp_path / "rolling.h5").read_bytes() == before


# ---------------------------------------------------------------- evaluated and filmed
def test_a_policy_is_evaluated_on_imported_goals_and_filmed(shapes, tmp_path, one_torch_thread, monkeypatch):
    import imageio.v3 as iio
    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.run import finetune
    from tests.helpers import FINETUNE_TINY, finetune_inputs

    tiny = (*FINETUNE_TINY, "sim.horizon=8", "evaluate.episodes=2")
    model, skel, goals = finetune_inputs(tmp_path, tiny)
    monkeypatch.setenv("SOFTGPT_GOALS", str(goals))
    policy = finetune("rolling", "sac", model, skel, tmp_path / "policy.pt", load_recipe(None, tiny), seed=0,
                      episodes=1)
    bank = goals / "rolling.h5"
    assert run("make-goals", "--task", "rolling", "--from", shapes["cube"], "--from", shapes["torus"],
               "-o", goals, *sets(tiny)).exit_code == 0
    out = tmp_path / "eval"
    res = run("evaluate", "--task", "rolling", "--policy", policy, "--goals", bank, "--imported", "--video",
              "-o", out, *sets(tiny))
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "rolling.json").read_text())
    assert set(summary["results"]) == {"policy", "default", "random"}  # no number for the oracle...
    assert "no oracle" in summary["absent"]["oracle"] and "absent" in res.output  # ...and it says so
    assert summary["goals"] == ["test/1 (cube.obj)", "test/2 (torus.obj)"]
    assert Path(summary["goals_picture"]).is_file()
    (video,) = summary["videos"]  # --video alone: the first episode
    frames = iio.imread(video)
    # every LQT point of every step (sim.lqt_points = 2 here, 10 by default), 640 x 640
    assert frames.shape[0] >= 8 * 2 + 1 and frames.shape[1:] == (640, 640, 3)
    assert "no ceiling" in summary["absent"]["ceiling"]  # no program, so no projected program either


@pytest.mark.parametrize("kind", ["interaction", "graph"])
def test_dataset_show_films_a_recorded_episode(kind, tmp_path):
    import imageio.v3 as iio
    from tests.helpers import write_graphs, write_interaction

    T = 4
    write_interaction(tmp_path / "inter.h5", T=T)
    data = tmp_path / "inter.h5"
    if kind == "graph":
        data = write_graphs(tmp_path / "graphs.h5", [tmp_path / "inter.h5"], [("knife", "ball")], episodes=1, T=T)
    res = run("dataset", "show", data, "--episode", "0", "-o", tmp_path / "ep.mp4")
    assert res.exit_code == 0, res.output
    frames = iio.imread(tmp_path / "ep.mp4")
    assert frames.shape == (T + 1, 320, 320, 3)
    one_error(run("dataset", "show", data, "--episode", "7", "-o", tmp_path / "x" / "ep.mp4"), tmp_path / "x",
              "no episode 7")


def test_a_gif_is_written_where_no_ffmpeg_is_found(tmp_path, monkeypatch):
    import imageio.v3 as iio
    from softgpt_cli.sim import render

    monkeypatch.setattr(render, "_has_ffmpeg", lambda: False)
    images = [np.full((320, 320, 3), 40 * i, np.uint8) for i in range(3)]
    out = render.write_video(images, tmp_path / "ep.mp4")
    assert out == tmp_path / "ep.gif" and not (tmp_path / "ep.mp4").exists()
    assert iio.imread(out).shape[:3] == (3, 320, 320)
