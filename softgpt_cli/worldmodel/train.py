"""Pre-train SoftGPT on graph files: AdamW, warm-up + cosine, clipping, exact resume, DDP.

The trainer owns the loop; the model owns its loss (``SoftGPT.forward``). A
checkpoint is one dict (model config and weights, optimizer, scheduler, step, RNG
states, run config, dataset hashes) written atomically every ``checkpoint_every``
steps to the output itself, so resuming is loading that dict and going on: the
sampler draws the same global batch from one shared generator on every rank,
which makes a resumed run bit-identical to an uninterrupted one on the CPU.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, replace
from pathlib import Path

import torch

from softgpt_cli import __version__
from softgpt_cli import dataformat as fmt
from softgpt_cli.common import Console, evenly_spaced, log, warn
from softgpt_cli.errors import UserError
from softgpt_cli.recipe_keys import hashed_section
from softgpt_cli.worldmodel.graph import ShiftedDataset, feature_stats, graph_features, scene_symmetry
from softgpt_cli.worldmodel.metrics import format_metrics, rollout_metrics, validation_loss
from softgpt_cli.checkpoint import atomic_write, load_checkpoint, rng_state, save_checkpoint, set_rng_state
from softgpt_cli.worldmodel.model import CHECKPOINT_KIND, SoftGPT, model_record


# ---------------------------------------------------------------- the pieces finetune reuses
def world_model_loss(model, batch, aux_weight: float = 1.0, node_weight: float = 1.0):
    """(loss, logs) of a graph.make_batch batch; works on a bare or a DDP-wrapped SoftGPT."""
    return model(batch, aux_weight=aux_weight, node_weight=node_weight)


def make_optimizer(model: SoftGPT, lr: float, weight_decay: float) -> torch.optim.AdamW:
    """AdamW with decay on matrices only (nanoGPT's grouping)."""
    params = [p for p in model.parameters() if p.requires_grad]
    decay = [p for p in params if p.dim() >= 2]
    no_decay = [p for p in params if p.dim() < 2]
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=lr, betas=(0.9, 0.95), fused=True)


def make_scheduler(optimizer, warmup: int, total: int) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up over ``warmup`` steps, then cosine decay to 10% at ``total``."""
    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / (warmup + 1)
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return 0.1 + 0.45 * (1 + math.cos(math.pi * progress))
    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def train_step(model, batch, optimizer, scheduler=None, grad_clip: float = 1.0,
               aux_weight: float = 1.0, node_weight: float = 1.0) -> dict[str, float]:
    """One optimiser step on a batch -> flat dict of scalars (losses/*, charts/grad_norm, charts/lr)."""
    loss, logs = world_model_loss(model, batch, aux_weight, node_weight)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    norm = torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip) if grad_clip > 0 else None
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    out = {k: float(v) for k, v in logs.items()}
    if norm is not None:
        out["charts/grad_norm"] = float(norm)
    out["charts/lr"] = optimizer.param_groups[0]["lr"]
    return out


# ---------------------------------------------------------------- data
def load_graph_episodes(paths: list[Path], valid_fraction: float, test_fraction: float, eval_episodes: int,
                        valid_paths: tuple[Path, ...] = ()):
    """Episodes of every graph file in three disjoint splits by episode -> (train, valid, test, info).

    test: the file's own seeded split (``dataformat.split_episodes`` with ``test_fraction`` and
    the file's ``split_seed``, so every run on the file holds out the same episodes), used only
    for the reported metrics. valid: a seeded share of the rest, for early stopping (empty when
    the files have too few episodes: then there is no early stopping). With ``valid_paths`` (other
    graph files, e.g. of explorers started anew), validation is their episodes instead, and the
    files' own seeded share stays held out unused, so the training split is the same either way.
    """
    if valid_fraction + test_fraction >= 1:
        raise UserError(f"pretrain.valid_fraction {valid_fraction} + pretrain.test_fraction {test_fraction} "
                        f"leave no training episodes; make their sum less than 1")
    splits = {"train": [], "valid": [], "test": []}
    keys: dict[str, list[str]] = {"valid": [], "test": []}
    hashes = []
    for path in paths:
        with fmt.open_dataset(path, "graph") as ds:
            refs = ds.episodes()
            test = fmt.test_split(ds, test_fraction)
            rest = [r.key for r in refs if r.key not in test]
            valid = set(fmt.split_episodes(rest, valid_fraction / max(1e-9, 1 - test_fraction), fmt.split_seed(ds) + 1))
            for ref in refs:
                ep = _episode(ds, ref)
                name = "test" if ref.key in test else "valid" if ref.key in valid else "train"
                splits[name].append(ep)
                if name != "train":
                    keys[name].append(f"{path.name}:{ref.key}")
        hashes.append({"path": str(path), "sha256": fmt.file_sha256(path)})
    if valid_paths:
        splits["valid"], keys["valid"] = [], []
        for path in valid_paths:
            with fmt.open_dataset(path, "graph") as ds:
                for ref in ds.episodes():
                    splits["valid"].append(_episode(ds, ref))
                    keys["valid"].append(f"{path.name}:{ref.key}")
            hashes.append({"path": str(path), "sha256": fmt.file_sha256(path), "role": "valid"})
    if not splits["train"] or not splits["test"]:
        raise UserError(f"pretrain needs training and test episodes (and validation episodes for early stopping); "
                        f"{', '.join(map(str, paths))} "
                        f"gave {', '.join(f'{len(v)} {k}' for k, v in splits.items())} (record more episodes)")
    K = {e["skeleton"].shape[1] for v in splits.values() for e in v}
    if len(K) > 1:
        raise UserError(f"graph files mix skeletons of {sorted(K)} nodes; skeletonise them with one K")
    # a file lists its episodes cell by cell: evaluate up to eval_episodes spread over each split
    pick = {name: evenly_spaced(len(splits[name]), eval_episodes) for name in ("valid", "test")}
    valid, test = ([splits[name][i] for i in pick[name]] for name in ("valid", "test"))
    return (splits["train"], valid, test,
            {"dataset_hashes": hashes, "valid_episodes": keys["valid"], "test_episodes": keys["test"],
             "evaluated_episodes": {name: [keys[name][i] for i in pick[name]] for name in ("valid", "test")},
             "n_object_nodes": K.pop()})


def _episode(ds, ref) -> dict:
    """One graph-file episode as the model reads it (graph.graph_features)."""
    return graph_features(ds.read(ref, ("skeleton", "radius", "link", "tool_pose", "contact")), ref.tool)


def split_sizes(**splits) -> dict[str, int]:
    """Episodes and graphs (steps) per split, as flat metric keys."""
    out = {}
    for name, eps in splits.items():
        out[f"split/{name}_episodes"] = len(eps)
        out[f"split/{name}_graphs"] = int(sum(len(e["contact"]) for e in eps))
        out[f"split/{name}_contact_graphs"] = int(sum(e["contact"].sum() for e in eps))
    return out


def _selection_score(model, valid) -> float:
    """Held-out 1-step latent MSE relative to persistence on contact steps (inf when there are none)."""
    m = rollout_metrics(model, valid, 1)
    p = m.get("latent/1step_persistence")
    return m["latent/1step_model"] / p if p else math.inf


# ---------------------------------------------------------------- distributed
def dist_setup(device: str):
    """(rank, world, device) under torchrun (WORLD_SIZE > 1), else (0, 1, device)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda given but no CUDA GPU is available")
    if world == 1:
        return 0, 1, torch.device(device)
    import torch.distributed as dist
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device == "cuda":
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
    else:
        dev = torch.device("cpu")
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(os.environ.get("LOCAL_WORLD_SIZE", world))))
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    return dist.get_rank(), world, dev


def metrics_path(output: Path) -> Path:
    """softgpt.pt -> softgpt.metrics.json, beside the checkpoint."""
    return output.with_name(output.stem + ".metrics.json")


def write_metrics(output: Path, step: int, metrics: dict) -> Path:
    """The metrics file beside the checkpoint, written atomically."""
    path = metrics_path(output)
    return atomic_write(path, json.dumps({"checkpoint": str(output), "step": step, **metrics}, indent=1))


def _load_resumable(output: Path) -> dict:
    # on the CPU: RNG states must stay CPU tensors; load_state_dict moves the rest
    try:
        return load_checkpoint(output, "SoftGPT pretrain checkpoint", kind=(CHECKPOINT_KIND, None),
                               keys=("run_config",))
    except UserError as e:
        raise UserError(f"{e}; choose another -o or pass --overwrite to replace it") from None


# ---------------------------------------------------------------- the loop
def pretrain(graph_paths: list[Path], output: Path, recipe, seed: int = 0, device: str = "cpu",
             overwrite: bool = False, stop_after: int | None = None, valid_paths: tuple[Path, ...] = ()) -> dict:
    """Train (or resume) SoftGPT on graph files; write the checkpoint and its metrics file.

    ``stop_after`` ends the loop after that many steps without a final save, as a
    kill would (tests use it); ``valid_paths``: graph files whose episodes are the validation split
    (``load_graph_episodes``). Returns the final metrics (empty when stopped). Torch runs
    on ``pretrain.threads`` threads meanwhile, and on its own setting again after.
    """
    from softgpt_cli.common import torch_threads
    with torch_threads(recipe.pretrain.threads):
        return Pretraining(graph_paths, output, recipe, seed, device, valid_paths).train(overwrite, stop_after)


class Pretraining:
    """One pretrain run: its data splits, model, optimiser and schedule, and the kept best weights."""

    def __init__(self, graph_paths: list[Path], output: Path, recipe, seed: int, device: str,
                 valid_paths: tuple[Path, ...] = ()):
        cfg = self.cfg = recipe.pretrain
        self.output, self.recipe, self.seed = Path(output), recipe, seed
        self.rank, self.world, self.dev = dist_setup(device)
        if cfg.threads > 0:  # also over the share of the cores dist_setup gives a CPU rank
            torch.set_num_threads(cfg.threads)
        if cfg.batch_size % self.world:
            raise UserError(f"pretrain.batch_size {cfg.batch_size} must be divisible by the {self.world} processes")
        self.train_eps, self.valid_eps, self.test_eps, self.info = load_graph_episodes(
            graph_paths, cfg.valid_fraction, cfg.test_fraction, cfg.eval_episodes, tuple(map(Path, valid_paths)))
        from softgpt_cli.worldmodel.shipped import graphs_sim
        self.sim = graphs_sim(graph_paths)  # recorded: finetune warns when a run's physics differ
        # what the trained weights depend on: a rerun must match it to resume (threads and
        # checkpoint spacing are how the run executes, not what it computes)
        settings = {k: v for k, v in hashed_section(asdict(cfg), "pretrain").items()
                    if k not in ("threads", "checkpoint_every")}
        self.run_config = {"pretrain": settings, "seed": seed,
                           "dataset_hashes": [h["sha256"] for h in self.info["dataset_hashes"]]}
        window, dev = cfg.model.window, self.dev
        self.train_set = ShiftedDataset(self.train_eps, window, dev)
        self.valid_set = ShiftedDataset(self.valid_eps, window, dev) if self.valid_eps else None
        self.test_set = ShiftedDataset(self.test_eps, window, dev)
        torch.manual_seed(seed)
        self.model = SoftGPT(replace(cfg.model, n_object_nodes=self.info["n_object_nodes"]))
        self.model.set_feature_stats(feature_stats(self.train_eps))
        self.model.to(dev)
        self.optimizer = make_optimizer(self.model, cfg.lr, cfg.weight_decay)
        self.scheduler = make_scheduler(self.optimizer, cfg.warmup, cfg.steps)
        self.gen = torch.Generator().manual_seed(seed)
        self.step, self.history = 0, []
        self.best = {"state": None, "step": None, "score": math.inf}  # the kept weights (keep_best)

    # ------------------------------------------------------------ resume and save
    def resume(self) -> dict | None:
        """Continue the checkpoint at the output; returns its metrics when it is already complete."""
        ckpt = _load_resumable(self.output)
        if ckpt.get("run_config") != self.run_config:
            diff = "; ".join(fmt.settings_diff(ckpt.get("run_config") or {}, self.run_config)[:6])
            raise UserError(f"{str(self.output)!r} was trained with other settings or data ({diff}); rerun with "
                            f"the same recipe, seed and inputs to resume, or pass --overwrite")
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        set_rng_state(ckpt["rng"], self.gen)
        self.step, self.history = ckpt["step"], ckpt["history"]
        self.best = {"state": ckpt.get("best_state"), "step": ckpt.get("best_step"),
                     "score": ckpt.get("best_score", math.inf)}
        return ckpt["metrics"] if ckpt.get("complete") else None

    def save(self, complete: bool = False, metrics: dict | None = None) -> None:
        info, best = self.info, self.best
        save_checkpoint(self.output, {
            **model_record(self.model), "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(), "step": self.step, "rng": rng_state(self.gen),
            "run_config": self.run_config, "recipe": self.recipe.to_json(), "dataset_hashes": info["dataset_hashes"],
            "valid_episodes": info["valid_episodes"], "test_episodes": info["test_episodes"],
            "evaluated_episodes": info["evaluated_episodes"], "history": self.history, "metrics": metrics or {},
            "complete": complete, "world_size": self.world, "best_state": best["state"], "best_step": best["step"],
            "best_score": best["score"], "softgpt_version": __version__, "sim": self.sim,
        })

    # ------------------------------------------------------------ the steps
    def train(self, overwrite: bool, stop_after: int | None) -> dict:
        cfg, rank = self.cfg, self.rank
        if self.valid_set is None and rank == 0:
            warn(f"no validation episodes ({len(self.train_eps) + len(self.test_eps)} episodes in all): no early "
                 f"stopping, the last step's weights are kept; record more episodes")
        if self.output.exists() and not overwrite:
            done = self.resume()
            if done is not None:
                if rank == 0:
                    write_metrics(self.output, self.step, done)
                    log(f"{self.output} is already complete ({self.step} of {cfg.steps} steps trained); metrics:")
                    for line in format_metrics(done):
                        log("  " + line)
                return done
            if rank == 0:
                log(f"resuming {self.output} at step {self.step}/{cfg.steps}")
        if rank == 0:
            log(f"SoftGPT {sum(p.numel() for p in self.model.parameters()):,} parameters; "
                f"{self.train_set.n_graphs} training graphs in {len(self.train_eps)} episodes ({len(self.train_set)} "
                f"windows of {self.train_set.window}), {len(self.valid_eps)} validation and {len(self.test_eps)} "
                f"test episodes; {self.world} process(es) on {self.dev}")
        net = self.model
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel
            net = DistributedDataParallel(self.model, device_ids=[self.dev.index] if self.dev.type == "cuda" else None)
        with Console.progress() as bar:
            task = bar.add_task("pretrain", total=cfg.steps, completed=self.step, visible=rank == 0)
            while self.step < cfg.steps:
                logs = self.train_step(net)
                bar.advance(task)
                Console.progress_note(self.step, cfg.steps, "steps")
                if rank == 0 and self.valid_set is not None and (self.step % cfg.valid_every == 0
                                                                 or self.step == cfg.steps):
                    self.validate(logs)
                if stop_after is not None and self.step >= stop_after:
                    return {}
                if rank == 0 and self.step % cfg.checkpoint_every == 0 and self.step < cfg.steps:
                    self.save()
        return self.finish() if rank == 0 else {}

    def train_step(self, net) -> dict:
        """One optimiser step on this rank's share of the global batch (one generator on every rank)."""
        cfg = self.cfg
        idx = torch.randint(len(self.train_set), (cfg.batch_size,), generator=self.gen)
        shard = idx.view(self.world, cfg.batch_size // self.world)[self.rank].to(self.dev)  # (B / world,)
        batch = scene_symmetry(self.train_set.batch(shard), cfg.augment, self.gen)
        logs = train_step(net, batch, self.optimizer, self.scheduler, cfg.grad_clip,
                          cfg.aux_weight, cfg.node_weight)
        self.step += 1
        return logs

    def validate(self, logs: dict) -> None:
        """Validation loss and the selection score; keep the weights when they are the best yet."""
        cfg, model, valid = self.cfg, self.model, self.valid_set
        logs.update(validation_loss(model, valid, cfg.batch_size, cfg.aux_weight, cfg.node_weight))
        score = _selection_score(model, valid)
        logs["valid/latent_1step_vs_persistence"] = score
        if cfg.keep_best and score < self.best["score"]:
            self.best = {"state": {k: v.detach().clone() for k, v in model.state_dict().items()},
                         "step": self.step, "score": score}
        self.history.append({"step": self.step, **logs})
        log(f"step {self.step}: train {logs['losses/total']:.4f} (latent {logs['losses/latent']:.4f}, "
            f"recon {logs['losses/recon']:.4f})  valid {logs['valid/total']:.4f}  1-step latent "
            f"{score:.3f} x persistence  lr {logs['charts/lr']:.2e}")

    def finish(self) -> dict:
        """Keep the best weights, measure them on the test split, save the complete checkpoint."""
        cfg, best, info = self.cfg, self.best, self.info
        if cfg.keep_best and best["state"] is not None:
            self.model.load_state_dict(best["state"])
            log(f"keeping the weights of step {best['step']} (validation 1-step latent error "
                f"{best['score']:.3f} x persistence)")
        # the reported figures are the test split's, which neither training nor the choice of step saw
        metrics = {"split": "test", **rollout_metrics(self.model, self.test_set, cfg.rollout_horizon),
                   **split_sizes(train=self.train_eps, valid=self.valid_eps, test=self.test_eps),
                   **{f"split/{k}_held_out_episodes": len(info[f"{k}_episodes"]) for k in ("valid", "test")}}
        has_valid = self.valid_set is not None
        metrics["best_step"] = best["step"] if cfg.keep_best and has_valid else self.step
        if has_valid:
            metrics["valid/latent_1step_vs_persistence"] = best["score"] if cfg.keep_best else \
                _selection_score(self.model, self.valid_set)
        self.save(complete=True, metrics=metrics)
        write_metrics(self.output, self.step, metrics)
        log(f"test split rollouts ({len(self.test_eps)} episodes, {metrics['frames/1step']} 1-step contact frames):")
        for line in format_metrics(metrics):
            log("  " + line)
        if metrics["frames/1step"] == 0:
            warn("no test step has tool-dough contact, so the rollout metrics are empty")
        for h in sorted({1, metrics["horizon"]}):
            if metrics.get(f"skeleton/{h}step_gain", 1.0) <= 0 or metrics.get(f"latent/{h}step_gain", 1.0) <= 0:
                warn(f"SoftGPT does not beat persistence at {h} step(s); train longer or on more data")
        return metrics
