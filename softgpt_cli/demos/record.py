"""What a demonstration is, and how one is recorded (kind ``demos``, datasets/FORMAT.md).

A demonstration is one episode of a task: the task's tool driven from a start shape through a
sequence of poses. Per demonstration the file holds the dough's surface clouds and particles at
every frame (the last frame is the demonstration's goal), the tool's absolute poses, the actions
that reproduce them (the env's actions in [-1, 1]^A: replayed from the same start they reach the
same poses), the env's rewards against the demonstration's own final state, the contact flags and
where it came from: a person's pose file (its name and sha256) or a task program (its parameters).

A person's pose file (``demos record``) has one row per frame, the first the tool's start pose:
CSV with the header ``tool,x,y,z,qw,qx,qy,qz,gap`` (``gap`` empty except for the dual flats), or
JSON ``{"tool": ..., "poses": [{"position": [x, y, z], "rotation": [w, x, y, z], "gap": g}, ...]}``.
Each step's action is solved for (Gauss-Newton on the tool's own differentiable action -> pose
map, ``Tool.next_pose_torch``, from the pose the previous action reached), so the poses must be
ones the tool's actions can reach one step at a time; a pose that is not is refused with how far off
it is.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from softgpt_cli import seeds
from softgpt_cli.errors import UserError

POSE_COLUMNS = ("tool", "x", "y", "z", "qw", "qx", "qy", "qz", "gap")
"""The CSV header of a pose file."""
TOLERANCE = {"position": 2e-3, "rotation": 0.02, "gap": 2e-3}
"""How close (dough units, radians) each recorded pose must come to the file's: a pose farther from
what one action can reach from the previous one is refused."""
KIND = "demos"


# ---------------------------------------------------------------- a person's pose file
def read_pose_file(path: Path, tool: str, horizon: int) -> np.ndarray:
    """The poses (n, D) of a pose file for ``tool``: finite, unit quaternions, inside the workspace
    and the tool's gap range, at most ``horizon`` steps (n - 1). One UserError otherwise."""
    from softgpt_cli.world import get_tool
    path = Path(path)
    if not path.is_file():
        raise UserError(f"pose file {str(path)!r} does not exist")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"pose file {str(path)!r} cannot be read ({e})") from None
    rows = _json_rows(text, path) if path.suffix.lower() == ".json" else _csv_rows(text, path)
    if not rows:
        raise UserError(f"pose file {str(path)!r} holds no poses")
    tools = {r[0] for r in rows}
    if tools != {tool}:
        raise UserError(f"pose file {str(path)!r} is for the {', '.join(sorted(tools))}, not the {tool} "
                        f"this task uses")
    spec = get_tool(tool)
    D = spec.pose_dim
    poses = np.zeros((len(rows), D), np.float64)
    for i, (_, pos, rot, gap) in enumerate(rows):
        if (gap is None) != (D == 7):
            raise UserError(f"pose file {str(path)!r}, row {i + 1}: the {tool} "
                            f"{'takes no gap' if D == 7 else 'needs a gap'}")
        poses[i, :3], poses[i, 3:7] = pos, rot
        if D > 7:
            poses[i, 7] = gap
    if not np.isfinite(poses).all():
        bad = int(np.flatnonzero(~np.isfinite(poses).all(1))[0])
        raise UserError(f"pose file {str(path)!r}, row {bad + 1}: a value is not a finite number")
    norm = np.linalg.norm(poses[:, 3:7], axis=1)
    if (np.abs(norm - 1) > 1e-3).any():
        bad = int(np.flatnonzero(np.abs(norm - 1) > 1e-3)[0])
        raise UserError(f"pose file {str(path)!r}, row {bad + 1}: the rotation (qw, qx, qy, qz) is not a unit "
                        f"quaternion (norm {norm[bad]:.4f})")
    lo, hi = spec.workspace()
    out = ((poses[:, :3] < lo - 1e-9) | (poses[:, :3] > hi + 1e-9)).any(1)
    if out.any():
        bad = int(np.flatnonzero(out)[0])
        raise UserError(f"pose file {str(path)!r}, row {bad + 1}: position {poses[bad, :3].round(4).tolist()} is "
                        f"outside the {tool}'s workspace {np.round(lo, 3).tolist()} - {np.round(hi, 3).tolist()}")
    if D > 7:
        (glo,), (ghi,) = spec.extra_bounds()
        off = (poses[:, 7] < glo - 1e-9) | (poses[:, 7] > ghi + 1e-9)
        if off.any():
            bad = int(np.flatnonzero(off)[0])
            raise UserError(f"pose file {str(path)!r}, row {bad + 1}: gap {poses[bad, 7]:.4f} is outside "
                            f"[{glo}, {ghi}]")
    if len(poses) - 1 > horizon:
        raise UserError(f"pose file {str(path)!r} has {len(poses) - 1} steps; an episode has at most sim.horizon "
                        f"= {horizon}")
    if len(poses) < 2:
        raise UserError(f"pose file {str(path)!r} has a start pose and no step")
    return poses


def _csv_rows(text: str, path: Path) -> list[tuple]:
    reader = csv.reader(line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#"))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        return []
    if tuple(header) != POSE_COLUMNS:
        raise UserError(f"pose file {str(path)!r} must start with the header {','.join(POSE_COLUMNS)}; "
                        f"it has {','.join(header)}")
    rows = []
    for i, r in enumerate(reader):
        if len(r) != len(POSE_COLUMNS):
            raise UserError(f"pose file {str(path)!r}, row {i + 1}: {len(r)} values, expected {len(POSE_COLUMNS)}")
        try:
            nums = [float(x) for x in r[1:8]]
            gap = float(r[8]) if r[8].strip() else None
        except ValueError:
            raise UserError(f"pose file {str(path)!r}, row {i + 1}: a value is not a number") from None
        rows.append((r[0].strip(), nums[:3], nums[3:7], gap))
    return rows


def _json_rows(text: str, path: Path) -> list[tuple]:
    try:
        d = json.loads(text)
        tool = str(d["tool"])
        rows = []
        for p in d["poses"]:
            pos, rot = [float(x) for x in p["position"]], [float(x) for x in p["rotation"]]
            if len(pos) != 3 or len(rot) != 4:
                raise ValueError("a position has 3 numbers and a rotation 4")
            gap = p.get("gap")
            rows.append((tool, pos, rot, None if gap is None else float(gap)))
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise UserError(f"pose file {str(path)!r} is not a pose file ({type(e).__name__}: {e}); see "
                        f"softgpt_cli/demos/record.py for the format") from None
    return rows


def write_pose_file(path: Path, tool: str, poses: np.ndarray) -> Path:
    """A pose file (CSV) of ``poses`` (n, D): what ``read_pose_file`` reads back."""
    lines = [",".join(POSE_COLUMNS)]
    for p in np.asarray(poses, np.float64):
        gap = f"{p[7]:.6f}" if len(p) > 7 else ""
        lines.append(",".join([tool, *(f"{x:.6f}" for x in p[:7]), gap]))
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


# ---------------------------------------------------------------- poses -> actions
def _pose_error(tool, got: np.ndarray, want: np.ndarray) -> dict:
    """Position (dough units), rotation (radians) and gap differences of two poses."""
    from softgpt_cli import quat
    dq = quat.qmul(quat.qconj(np.asarray(want[3:7], np.float64)), np.asarray(got[3:7], np.float64))
    angle = 2 * float(np.arccos(min(1.0, abs(float(dq[0])))))
    out = {"position": float(np.linalg.norm(got[:3] - want[:3])), "rotation": angle}
    if len(want) > 7:
        out["gap"] = float(abs(got[7] - want[7]))
    return out


def actions_for(tool, poses: np.ndarray, scale: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """The actions (n-1, A) in [-1, 1] that take the tool through ``poses`` (n, D), and the poses they
    reach (each step solved from the pose the previous action reached, so errors do not add up).
    A pose farther than TOLERANCE from what one action can reach is one UserError (``where``: the file)."""
    import torch
    s = torch.as_tensor(np.asarray(scale, np.float64))
    A = len(scale)
    reached = [np.asarray(poses[0], np.float64)]
    actions = []
    for t in range(1, len(poses)):
        p = torch.as_tensor(reached[-1])
        want = torch.as_tensor(np.asarray(poses[t], np.float64))

        def residual(a, p=p, want=want):
            nxt = tool.next_pose_torch(p, a, s)
            q = nxt[3:7] * torch.sign((nxt[3:7] * want[3:7]).sum() + 1e-12)  # q and -q are one rotation
            return torch.cat([nxt[:3] - want[:3], q - want[3:7], nxt[7:] - want[7:]])

        a = torch.zeros(A, dtype=torch.float64)
        for _ in range(25):  # projected Gauss-Newton on the box [-1, 1]^A
            r = residual(a)
            J = torch.autograd.functional.jacobian(residual, a)
            step = torch.linalg.lstsq(J, -r.unsqueeze(-1)).solution.squeeze(-1)
            a = (a + step).clamp(-1, 1)
            if float(step.abs().max()) < 1e-10:
                break
        got = tool.next_pose_torch(p, a, s).numpy()
        err = _pose_error(tool, got, poses[t])
        over = {k: v for k, v in err.items() if v > TOLERANCE[k]}
        if over:
            k, v = max(over.items(), key=lambda kv: kv[1] / TOLERANCE[kv[0]])
            units = "radians" if k == "rotation" else "dough units"
            raise UserError(f"{where}, row {t + 1}: the {tool.name}'s actions cannot reach this pose from the one "
                            f"before: it stays {v:.4f} {units} off in {k} (one action moves it at most "
                            f"{np.round(np.asarray(scale), 4).tolist()} per dimension; tolerance "
                            f"{TOLERANCE[k]}); take smaller steps or keep to the tool's motions")
        actions.append(a.numpy().astype(np.float32))
        reached.append(got)
    return np.stack(actions), np.stack(reached)


# ---------------------------------------------------------------- replaying in the simulator
def demo_env(task: str, sim_cfg, device: str = "cpu"):
    """The task's DoughEnv (its tool, start shape and yield stress), targeting nothing yet."""
    from softgpt_cli.sim.env import DoughEnv
    from softgpt_cli.sim.goals import task_sim
    from softgpt_cli.world import get_task
    t = get_task(task)
    return DoughEnv(t.tool, t.shape, task_sim(t.name, sim_cfg), target="initial", device=device)


def start_seed(seed: int, index: int) -> int:
    """The start shape of demonstration ``index`` of a run of ``seed`` (disjoint from every goal bank's)."""
    return seeds.seed("demo", seed=seed, index=index)


def play(env, start: int, actions: np.ndarray, first_pose: np.ndarray | None = None) -> dict:
    """Run ``actions`` (T, A) from the settled start shape of seed ``start`` (the tool at ``first_pose``,
    or the tool's own start pose); returns the episode's arrays in the demos schema, the rewards the
    env gives against the episode's own final state."""
    from softgpt_cli.finetune.relabel import env_target
    from softgpt_cli.sim.metrics import Tracker
    options = {"start_seed": start, **({} if first_pose is None else {"pose": np.asarray(first_pose)})}
    obs, _ = env.reset(seed=start, options=options)
    points, particles, poses, contact = [obs["points"]], [env.particles()], [obs["pose"]], []
    for t, a in enumerate(np.asarray(actions, np.float32)):
        obs, _, _, _, info = env.step(a)
        if info.get("blowup"):
            raise UserError(f"the simulator blew up at step {t + 1} of the demonstration; take smaller or slower "
                            f"steps")
        points.append(obs["points"]), particles.append(env.particles()), poses.append(obs["pose"])
        contact.append(bool(info.get("contact", False)))
    tool = env.tool

    def tool_args(pose):
        return tool.prim_poses(pose)[0], (lambda pts: tool.sdf(pose, pts))
    tracker = Tracker(env_target(particles[-1], env.cfg), particles[0], *tool_args(poses[0]))
    loss = [tracker.initial["loss"]] + [tracker.measure(x, *tool_args(p))["loss"]
                                        for x, p in zip(particles[1:], poses[1:])]
    return {"points": np.stack(points).astype(np.float32), "particles": np.stack(particles).astype(np.float32),
            "tool_pose": np.stack(poses).astype(np.float32), "action": np.asarray(actions, np.float32),
            "reward": (np.asarray(loss[:-1]) - np.asarray(loss[1:])).astype(np.float32),
            "contact": np.asarray(contact, bool)}


# ---------------------------------------------------------------- the file
def demo_settings(task: str, sim_cfg) -> dict:
    """What a demos file and a run must agree on (and a rerun, to add to it)."""
    from softgpt_cli.sim.goals import sim_settings
    from softgpt_cli.world import get_task
    return {"stage": "demos", "task": get_task(task).name, "seeds": seeds.VERSION, "sim": sim_settings(task, sim_cfg)}


def open_writer(path: Path, task: str, recipe, seed: int, parents: list[dict], overwrite: bool, extra=None):
    from softgpt_cli import dataformat as fmt
    return fmt.DatasetWriter(path, KIND, recipe.to_json(), seed, parents,
                             {**demo_settings(task, recipe.sim), **(extra or {})},
                             overwrite=overwrite, valid_fraction=0.0)


DEMO_SOURCES = ("program", "perturbed", "solver")
"""What ``demos make`` demonstrates: the task's program with drawn parameters, that program with noise on
its actions (goals.noise, goals.noise_share: goals no program makes), or ``softgpt solve``'s solutions
for a bank's training goals."""


def make_demos(path: Path, task: str, recipe, seed: int, count: int, device: str = "cpu",
               overwrite: bool = False, source: str = "program", goals: Path | None = None) -> Path:
    """The scripted demonstrator (``softgpt demos make``): ``count`` demonstrations of ``source``
    (DEMO_SOURCES), the programs from the demo seed stream of ``seed``, the solver's on the first
    ``count`` training goals of the bank ``goals``; resumable (a rerun adds what is missing), and
    demonstration i is the same in a file of any ``count`` > i."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.common import log
    from softgpt_cli.sim.programs import draw_params, perturbed_actions, scripted_actions
    from softgpt_cli.world import get_task
    task = get_task(task).name
    if source not in DEMO_SOURCES:
        raise UserError(f"--source must be one of {', '.join(DEMO_SOURCES)}, got {source!r}")
    scripted_actions(task, recipe.sim)  # a program longer than the horizon: refused before anything is written
    extra, parents, bank = {}, [], None
    if source == "perturbed":
        extra = {"source": source, "noise": recipe.goals.noise, "noise_share": recipe.goals.noise_share}
    elif source == "solver":
        from softgpt_cli.sim.goals import bank_or_default, read_bank
        bank = read_bank(bank_or_default(task, goals), task, recipe.sim)
        train = bank.split("train")
        if len(train) < count:
            raise UserError(f"{str(bank.path)!r} holds {len(train)} training goals, fewer than -n {count}")
        parents = fmt.parent_record([bank.path])
        extra = {"source": source, "bank": parents[0]["sha256"], "solve": recipe.section_hash("solve")}
    writer = open_writer(path, task, recipe, seed, parents, overwrite, extra)
    try:
        done = len(writer.episodes())
        if done < count:
            from softgpt_cli.sim.engine import init_taichi
            init_taichi(device, recipe.sim.deterministic, recipe.sim.threads)
            solved = {}
            if bank is not None:
                from softgpt_cli.solve.solutions import solutions
                solved = solutions(task, recipe, bank, train[done:count], seed, device, 1,
                                   Path(str(path) + ".solve"))
            env = demo_env(task, recipe.sim, device)
            for i in range(done, count):
                if bank is not None:
                    g = train[i]
                    found = solved[g.label]
                    start, pose = g.seed, g.initial_pose
                    actions = np.asarray(found["actions"], np.float32)
                    what = {"kind": "solver", "task": task, "goal": g.label, "method": found["method"],
                            "params": g.params}
                else:
                    start, pose = start_seed(seed, i), None
                    rng = seeds.child(start, "params")
                    params = draw_params(task, rng)
                    actions = np.stack(scripted_actions(task, recipe.sim, params))
                    if source == "perturbed":
                        actions = np.stack(perturbed_actions(list(actions), rng, recipe.goals.noise,
                                                             recipe.goals.noise_share))
                    what = {"kind": source, "task": task, "params": params}
                data = play(env, start, actions, pose)
                writer.write_episode(task, get_task(task).shape, data, {"seed": start, "source": json.dumps(what)})
                log(f"demonstration {i + 1}/{count}: {task} {source} {what.get('goal', what['params'])}")
            env.close()
        return writer.finalize()
    finally:
        writer.close()


def read_demos(path: Path, task: str, sim_cfg) -> list[dict]:
    """The demonstrations of a demos file for ``task`` at ``sim_cfg``'s settings: per demonstration its
    arrays (demos schema), ``source`` and ``seed``. One UserError for another kind, task or physics."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.world import get_task
    name = get_task(task).name
    with fmt.open_dataset(path, KIND) as ds:
        have = ds.settings()
        want = demo_settings(name, sim_cfg)
        if have.get("task") != name:
            raise UserError(f"{str(path)!r} holds demonstrations of {have.get('task')!r}, not {name!r}")
        diff = [f"{k} {have['sim'].get(k)!r} in the file, {want['sim'].get(k)!r} now"
                for k in sorted(set(want["sim"]) | set(have.get("sim", {})))
                if have.get("sim", {}).get(k) != want["sim"].get(k)]
        if diff:
            raise UserError(f"{str(path)!r} was recorded with other sim settings than this run's "
                            f"({'; '.join(diff[:3])}); record it again with the run's recipe")
        out = []
        for ref in ds.episodes():
            d = ds.read(ref)
            at = ds.episode_attrs(ref)
            out.append({**d, "key": ref.key, "seed": int(at["seed"]), "source": json.loads(at["source"])})
    if not out:
        raise UserError(f"{str(path)!r} holds no demonstrations")
    return out


def demo_goal(demo: dict, sim_cfg, index: int = 0):
    """A demonstration as a goal made by actions (sim.goals.Goal): its start, its first pose, its final
    state and its actions (the goal's oracle is their replay), so a policy can be run on it
    (``GoalEnv.reset(options={"goal": ...})``) and scored like on a bank goal; ``make-goals --demos``
    adds such goals to a bank."""
    from softgpt_cli.sim.goals import Goal
    return Goal(split="demo", index=index, seed=int(demo["seed"]), params=dict(demo["source"].get("params", {})),
                initial_particles=demo["particles"][0], initial_pose=demo["tool_pose"][0],
                particles=demo["particles"][-1], grid=sim_cfg.grid,
                actions=np.asarray(demo["action"], np.float32), made="demo")
