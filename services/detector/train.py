"""Training loop for the detector: dataset cache, anchors, progress with ETA, checkpoints.

``train(cfg)`` renders the training set with the camera simulator if it is not cached
(``runs/detector/data/``), fits the nine anchors by k-means on the training boxes, and runs
AdamW with a warm-up and cosine decay on augmented crops. Every ``log_every`` steps it logs
loss terms, throughput and the ETA; every ``ckpt_every`` steps and at the end it writes
``last.pt`` (model, optimiser, step, anchors, config) so an interrupted run resumes where
it stopped. torch runs on ``threads`` CPU threads (2 on the shared build machine).

Two additions for a short CPU schedule: an exponential moving average of the weights
(``ema_decay``; the average, not the last iterate, is what :func:`load_checkpoint` returns
and so what is evaluated and exported), and hard-negative mining at the fractions
``mine_at`` of the run: the averaged model is run over ``mine_frames`` random training
frames and its confident false detections become crop centres for ``hard_fraction`` of the
crops (:mod:`services.detector.hard_negatives`).
"""

from __future__ import annotations

import copy
import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from common.logs import kv
from services.detector.classes import DETECTOR_CLASSES
from services.detector.data import CropDataset, collate, kmeans_anchors
from services.detector.hard_negatives import mine_hard_negatives
from services.detector.loss import yolo_loss
from services.detector.model import build_model
from services.detector.real_video import SPLIT_PATH, build_video_cache, load_split
from simulators.frame_dataset import build_dataset, load_labels

__all__ = ["ModelEMA", "TrainConfig", "dataset_dir", "load_checkpoint", "train"]

log = logging.getLogger("uavfuse.detector.train")


@dataclass
class TrainConfig:
    out_dir: str = "runs/detector"
    train_frames: int = 6000
    train_seed: int = 1
    eval_frames: int = 600
    eval_seed: int = 1001
    backbone: str = "tiny"
    widths: tuple = (16, 24, 48, 96, 128, 256)
    input_size_hw: tuple = (512, 640)  # nominal inference input (a 640x512 frame at scale 1, 1280x720 at 0.5)
    classes: tuple = DETECTOR_CLASSES
    real_root: str = ""  # labelled real videos (drone-videos layout); "" for rendered frames only
    real_split: str = str(SPLIT_PATH)  # whole-video split: only its "train" videos are read
    real_sensor: str = "visible"
    real_every: int = 6  # every k-th frame of each training video
    extra_data: tuple = ()  # more training caches (services.detector.formats: YOLO / COCO folders)
    init_onnx: str = ""  # warm start (fine-tune) from an exported model of the same backbone
    crop_px: int = 128
    crops_per_frame: int = 2
    batch: int = 32
    epochs: int = 60
    lr: float = 2e-3
    weight_decay: float = 5e-4
    warmup_steps: int = 200
    threads: int = 2
    seed: int = 0
    log_every: int = 20
    ckpt_every: int = 200
    max_minutes: float = 0.0  # 0: no time limit
    data_scale: float = 0.5
    render_modality: str = "visible"  # rendered frames: "visible" (camera_render) or "thermal" (thermal_render)
    render_scenery: bool = False  # rendered frames show ground, fields, treelines, buildings below the horizon
    render_repeat: int = 1  # the rendered training set is drawn this many times per epoch (mixing with real sets)
    ema_decay: float = 0.999  # 0: no weight average
    ema_ramp_steps: int = 500  # decay ramps up as 1 - exp(-updates / ramp)
    target_fraction: float = 0.7  # crops centred near a target
    hard_fraction: float = 0.15  # crops centred on mined hard negatives (once mined)
    mine_at: tuple = (0.3, 0.55, 0.8)  # run fractions at which hard negatives are (re)mined
    mine_frames: int = 500
    extra: dict = field(default_factory=dict)


class ModelEMA:
    """Exponential moving average of a model's weights and buffers (BN statistics included).

    ``decay_k = decay * (1 - exp(-k / ramp_steps))`` after ``k`` updates, so the average
    follows the fast early changes and smooths the late ones.
    """

    def __init__(self, model: torch.nn.Module, decay: float = 0.999, ramp_steps: int = 500, updates: int = 0):
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.decay, self.ramp_steps, self.updates = float(decay), int(ramp_steps), int(updates)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1.0 - math.exp(-self.updates / self.ramp_steps))
        src = model.state_dict()
        for name, v in self.module.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(src[name].detach(), alpha=1.0 - d)
            else:
                v.copy_(src[name])


def dataset_dir(cfg: TrainConfig, split: str) -> Path:
    """The rendered cache of ``split``; thermal and scenery sets carry it in the name (visible names as before)."""
    n, seed = (cfg.train_frames, cfg.train_seed) if split == "train" else (cfg.eval_frames, cfg.eval_seed)
    kind = ("_thermal" if cfg.render_modality == "thermal" else "") + ("_scenery" if cfg.render_scenery else "")
    scale = f"_s{cfg.data_scale:g}" if split == "train" and cfg.render_modality == "thermal" else ""
    return Path(cfg.out_dir) / "data" / f"{split}{kind}{scale}_seed{seed}_n{n}"


def video_dir(cfg: TrainConfig) -> Path:
    return Path(cfg.out_dir) / "data" / f"video_{cfg.real_sensor}_train_every{cfg.real_every}"


def training_dirs(cfg: TrainConfig) -> list[Path]:
    """Every training cache of the run (rendered, real video, extra), built when missing."""
    dirs = [ensure_dataset(cfg, "train")] if cfg.train_frames > 0 else []
    if cfg.real_root:
        names = load_split(cfg.real_split)["train"]
        dirs.append(build_video_cache(video_dir(cfg), cfg.real_root, names, cfg.real_sensor, cfg.real_every,
                                      progress=log.info))
    dirs += [Path(d) for d in cfg.extra_data]
    if not dirs:
        raise ValueError("no training data: set train_frames, real_root or extra_data")
    return dirs


def ensure_dataset(cfg: TrainConfig, split: str) -> Path:
    d = dataset_dir(cfg, split)
    if (d / "meta.json").exists():
        return d
    log.info("rendering dataset %s", kv(split=split, dir=d, modality=cfg.render_modality, scenery=cfg.render_scenery))
    kw = {"modality": cfg.render_modality, "scenery": cfg.render_scenery}
    if split == "train":
        build_dataset(d, cfg.train_frames, cfg.train_seed, store="array", scale=cfg.data_scale, frames_per_camera=4,
                      progress=log.info, chunk_frames=200, workers=cfg.threads, **kw)
    else:
        build_dataset(d, cfg.eval_frames, cfg.eval_seed, store="jpeg", frames_per_camera=4, progress=log.info, **kw)
    return d


def fit_anchors(data_dirs: list[Path]) -> np.ndarray:
    wh = []
    for d in data_dirs:
        meta, recs = load_labels(d)
        s = float(meta["scale"])
        wh += [((b[2] - b[0]) * s, (b[3] - b[1]) * s) for r in recs for lab in r["labels"] if lab["detectable"]
               for b in [lab["bbox_px"]]]
    return np.round(kmeans_anchors(np.asarray(wh), 9), 1)


def _card_of(onnx_path: str) -> dict:
    from services.camera.detector import card_path_for

    return json.loads(card_path_for(onnx_path).read_text())


def _warm_start(model, cfg: TrainConfig, ds: CropDataset) -> None:
    from services.detector.warm_start import load_onnx_weights

    card = _card_of(cfg.init_onnx)
    if card.get("backbone") != cfg.backbone or list(card.get("widths") or []) != list(cfg.widths):
        raise ValueError(f"{cfg.init_onnx}: backbone {card.get('backbone')} {card.get('widths')} does not match "
                         f"{cfg.backbone} {list(cfg.widths)}")
    calib = [collate([ds[int(i)] for i in idx])[0] for idx in
             np.random.default_rng(cfg.seed).choice(len(ds), (4, cfg.batch), replace=len(ds) < 4 * cfg.batch)]
    n = load_onnx_weights(model, cfg.init_onnx, list(card["classes"]), list(cfg.classes), calib, cfg.seed)
    log.info("warm start %s", kv(onnx=cfg.init_onnx, convs=n, classes=card["classes"]))


def load_checkpoint(path: str | Path):
    """(model in eval mode, checkpoint dict) from a ``.pt`` checkpoint: the weight average when it has one."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    c = ck["config"]
    classes = tuple(c.get("classes") or ("helicopter", "quadrotor", "bird"))  # runs before classes were recorded
    model = build_model(len(classes), c["backbone"], tuple(c["widths"]) if c["backbone"] == "tiny" else None)
    model.load_state_dict(ck["ema"] if ck.get("ema") is not None else ck["model"])
    return model.eval(), ck


def train(cfg: TrainConfig, resume: bool = True) -> Path:
    """Train; returns the path of the final checkpoint (``last.pt``)."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "last.pt"
    data = training_dirs(cfg)
    repeats = [cfg.render_repeat if k == 0 and cfg.train_frames > 0 else 1 for k in range(len(data))]
    ds = CropDataset(data, cfg.crop_px, cfg.crops_per_frame, seed=cfg.seed, target_fraction=cfg.target_fraction,
                     hard_fraction=cfg.hard_fraction, classes=tuple(cfg.classes), repeats=repeats)
    n_cls = len(cfg.classes)
    model = build_model(n_cls, cfg.backbone, tuple(cfg.widths) if cfg.backbone == "tiny" else None)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = len(ds) // cfg.batch
    total = steps_per_epoch * cfg.epochs
    step, history, elapsed0, n_mined = 0, [], 0.0, 0
    ema = ModelEMA(model, cfg.ema_decay, cfg.ema_ramp_steps) if cfg.ema_decay > 0 else None
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        step, anchors, history = ck["step"], np.asarray(ck["anchors"]), ck.get("history", [])
        elapsed0 = float(ck.get("elapsed_s", 0.0))
        if ema is not None:
            ema.module.load_state_dict(ck["ema"] if ck.get("ema") is not None else ck["model"])
            ema.updates = int(ck.get("ema_updates", step))
        ds.hard_negatives = np.asarray(ck.get("hard_negatives", np.zeros((0, 5))), float).reshape(-1, 5)
        n_mined = int(ck.get("n_mined", 0))
        log.info("resumed %s", kv(checkpoint=ckpt_path, step=step, of=total, hard_negatives=len(ds.hard_negatives)))
    else:
        if cfg.init_onnx:  # fine-tuning keeps the heads' anchors
            anchors = np.asarray(_card_of(cfg.init_onnx)["outputs"]["anchors_px"], float)
            _warm_start(model, cfg, ds)
            if ema is not None:
                ema = ModelEMA(model, cfg.ema_decay, cfg.ema_ramp_steps)
        else:
            anchors = fit_anchors(data)
        log.info("anchors %s", kv(anchors_px=anchors.tolist()))
    anchors_t = torch.tensor(anchors, dtype=torch.float32)

    def progress(k: int) -> float:
        # fraction done: by steps, or by wall time when a time limit is set (whichever is further)
        frac = k / max(total, 1)
        if cfg.max_minutes:
            frac = max(frac, (elapsed0 + time.monotonic() - t_start) / (cfg.max_minutes * 60))
        return min(1.0, frac)

    def lr_at(k: int) -> float:
        if k < cfg.warmup_steps:
            return cfg.lr * (k + 1) / cfg.warmup_steps
        return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress(k))))

    def save() -> None:
        tmp = ckpt_path.with_suffix(".tmp")
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                    "ema": ema.module.state_dict() if ema is not None else None,
                    "ema_updates": ema.updates if ema is not None else 0,
                    "hard_negatives": ds.hard_negatives.tolist(), "n_mined": n_mined,
                    "anchors": anchors.tolist(), "config": asdict(cfg), "history": history,
                    "data_dirs": [str(d) for d in data], "crops_per_epoch": len(ds),
                    "steps_total": total, "elapsed_s": elapsed0 + time.monotonic() - t_start}, tmp)
        tmp.replace(ckpt_path)

    t_start, step0 = time.monotonic(), step
    g = torch.Generator().manual_seed(cfg.seed + step)
    model.train()
    running = None
    while step < total:
        loader = torch.utils.data.DataLoader(ds, batch_size=cfg.batch, shuffle=True, collate_fn=collate,
                                             num_workers=0, drop_last=True, generator=g)
        for x, t, ign in loader:
            if step >= total:
                break
            for pg in opt.param_groups:
                pg["lr"] = lr_at(step)
            loss, parts = yolo_loss(model(x), t, anchors_t, ign, n_cls)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            if ema is not None:
                ema.update(model)
            step += 1
            if n_mined < len(cfg.mine_at) and cfg.hard_fraction > 0 and progress(step) >= cfg.mine_at[n_mined]:
                t_m = time.monotonic()
                pick = np.random.default_rng(cfg.seed + step).choice(
                    len(ds.records), min(cfg.mine_frames, len(ds.records)), replace=False)
                ds.hard_negatives = mine_hard_negatives(ema.module if ema is not None else model, ds.frames, ds.boxes,
                                                        np.sort(pick), anchors, n_cls)
                model.train()
                n_mined += 1
                log.info("hard negatives %s", kv(step=step, frames=len(pick), found=len(ds.hard_negatives),
                                                 seconds=time.monotonic() - t_m))
            running = float(loss.detach()) if running is None else 0.95 * running + 0.05 * float(loss.detach())
            if step % cfg.log_every == 0 or step == total:
                el = time.monotonic() - t_start
                rate = (step - step0) / max(el, 1e-9)
                eta_s = (total - step) / max(rate, 1e-9)
                if cfg.max_minutes:
                    eta_s = min(eta_s, max(0.0, cfg.max_minutes * 60 - elapsed0 - el))
                history.append({"step": step, "loss": running, **parts})
                log.info("train %s", kv(step=step, of=total, epoch=f"{step / steps_per_epoch:.2f}", loss=running,
                                        box=parts["box"], obj=parts["obj"], cls=parts["cls"], lr=lr_at(step),
                                        img_per_s=rate * cfg.batch, eta_min=eta_s / 60))
            if step % cfg.ckpt_every == 0:
                save()
            if cfg.max_minutes and elapsed0 + (time.monotonic() - t_start) > cfg.max_minutes * 60:
                log.warning("time limit reached %s", kv(step=step, of=total))
                total = step
                break
    save()
    (out / "train_summary.json").write_text(json.dumps({"steps": step, "config": asdict(cfg),
                                                        "anchors_px": anchors.tolist(),
                                                        "history_tail": history[-5:]}, indent=1))
    return ckpt_path
