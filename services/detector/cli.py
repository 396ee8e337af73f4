"""``uavfuse detector``: train, export and evaluate the camera detector.

Sub-actions:

* ``train``: render (or reuse) the simulated training set, train with progress and ETA,
  resume from ``OUT/last.pt``; then evaluate on the held-out set unless ``--no-eval``.
* ``export``: checkpoint -> ONNX (opset 17) + model card JSON beside it; optional int8
  static quantisation calibrated on simulated training frames (``--int8``).
* ``train-verifier``: fit the crop verifier (:mod:`services.detector.verifier_train`) on a
  shipped detector's boxes over training caches, export it, and name it in the detector's card.
* ``evaluate``: held-out metrics (AP50, AP50-95 by size and light, confusion) of an ONNX
  model through the runtime detector (the agent's own inference path).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from common.exitcodes import FAILURE, OK
from common.logs import kv, setup_logging

log = logging.getLogger("uavfuse.detector")

# int8 settings chosen by measurement (percentile: on the real tune videos MinMax lost 14 AP50 points; model card)
# (--calib-set balanced: +5 AP50 points and +4 class-accuracy points on the tune videos for runs/detector-real2;
# mixed stays the default so exports of other models, thermal ones included, are unchanged)
INT8_DEFAULTS = {"n_frames": 64, "calibrate_method": "percentile", "keep_float": "first+heads", "calib_set": "mixed",
                 "percentile": 99.999}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    sub = p.add_subparsers(dest="action", required=True)
    t = sub.add_parser("train", help="train the detector on simulated frames")
    t.add_argument("--out", default="runs/detector", help="run directory (checkpoints, dataset cache)")
    t.add_argument("--backbone", default="tiny", choices=["tiny", "darknet53"])
    t.add_argument("--frames", type=int, default=6000, help="training frames to render")
    t.add_argument("--eval-frames", type=int, default=600, help="held-out frames (different seed)")
    t.add_argument("--seed", type=int, default=1, help="training data seed (held-out uses seed + 1000)")
    t.add_argument("--epochs", type=int, default=60)
    t.add_argument("--batch", type=int, default=32)
    t.add_argument("--crop", type=int, default=128, help="training crop side, pixels at the working scale")
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--max-minutes", type=float, default=55.0,
                   help="wall-time limit, 0 for none (the lr schedule follows it)")
    t.add_argument("--real", default=None, metavar="DIR",
                   help="labelled real videos (drone-videos layout: NAME.mp4 + NAME.json per video); the training "
                        "videos of --split are read, every --real-every-th frame")
    t.add_argument("--split", default=None, help="whole-video split JSON (default: services/detector/splits/)")
    t.add_argument("--real-every", type=int, default=6)
    t.add_argument("--render-modality", default="visible", choices=["visible", "thermal"],
                   help="what the --frames rendered frames are: visible (camera_render) or thermal "
                        "(thermal_render, 640x512 thermal lenses); with --real, they train together with the real videos")
    t.add_argument("--render-scenery", action="store_true",
                   help="rendered frames show ground, fields, treelines and buildings below the horizon")
    t.add_argument("--render-repeat", type=int, default=1,
                   help="draw the rendered frames this many times per epoch (weights them against --real/--data sets)")
    t.add_argument("--data-scale", type=float, default=0.5,
                   help="rendered training frames are stored at this scale of the source (0.5: 1280x720 -> 640x360; "
                        "1 keeps a 640x512 thermal frame at the size the detector runs it)")
    t.add_argument("--data", action="append", default=[], metavar="CACHE",
                   help="another training cache (see 'detector import'); repeatable")
    t.add_argument("--init", default=None, metavar="ONNX",
                   help="fine-tune: start from this exported model (same backbone), keeping its anchors")
    t.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    t.add_argument("--no-eval", action="store_true", help="skip the held-out evaluation")
    e = sub.add_parser("export", help="export a checkpoint to ONNX with its model card")
    e.add_argument("--checkpoint", default="runs/detector/last.pt")
    e.add_argument("--out", default="deploy/models/uavfuse-yolov3-tiny.onnx")
    e.add_argument("--input-hw", type=int, nargs=2, default=None, metavar=("H", "W"),
                   help="export at another input size (multiples of 32), e.g. 256 416")
    e.add_argument("--static-input", action="store_true",
                   help="fix the input at --input-hw (default: free height/width, large frames keep the training scale)")
    e.add_argument("--int8", action="store_true", help="also write <out>-int8.onnx (static quantisation)")
    e.add_argument("--calib-frames", type=int, default=INT8_DEFAULTS["n_frames"],
                   help="training-set frames to calibrate on (never held-out ones)")
    e.add_argument("--calib-method", default=INT8_DEFAULTS["calibrate_method"], choices=["minmax", "entropy", "percentile"])
    e.add_argument("--keep-float", default=INT8_DEFAULTS["keep_float"], choices=["none", "heads", "first+heads"],
                   help="convs left in float: none, the three head output convs, or those and the first conv")
    e.add_argument("--calib-set", default=INT8_DEFAULTS["calib_set"], choices=["mixed", "balanced"],
                   help="calibration frames: mixed (an equal share of every training cache) or balanced (real "
                        "training-video frames, an equal share per class, preprocessed as the runtime)")
    e.add_argument("--calib-percentile", type=float, default=INT8_DEFAULTS["percentile"],
                   help="percentile of --calib-method percentile")
    e.add_argument("--calib-seed", type=int, default=7, help="which balanced frames are drawn (--calib-set balanced)")
    e.add_argument("--percentile-tails", default="abs", choices=["abs", "both"],
                   help="percentile of |x| (onnxruntime's default) or of each tail of the raw values")
    e.add_argument("--bias-frames", type=int, default=0,
                   help="correct the float heads' class-logit biases for int8's mean shift on this many frames")
    e.add_argument("--bias-seed", type=int, default=5, help="which frames the bias correction draws (balanced)")
    e.add_argument("--metrics", default=None, help="held-out metrics JSON to put into the card")
    e.add_argument("--notes", default=None, help="free-text provenance for the card's training section")
    m = sub.add_parser("import", help="a YOLO folder (data.yaml) or COCO JSON -> a training cache (for --data)")
    m.add_argument("source", help="data.yaml of a YOLO folder, or a COCO JSON file")
    m.add_argument("out", help="cache directory to write")
    m.add_argument("--split", default="train", help="YOLO split to read (train, val, test)")
    m.add_argument("--map", action="append", default=[], metavar="NAME=CLASS",
                   help="map a dataset class name to a detector class (or to 'none' to drop it); repeatable")
    r = sub.add_parser("train-verifier", help="fit the crop verifier on a detector's boxes (training caches only)")
    r.add_argument("--detector", default="deploy/models/uavfuse-yolov3-tiny-int8.onnx")
    r.add_argument("--cache", action="append", required=True, metavar="DIR",
                   help="training cache (real-video cache, rendered train set, imported set); repeatable")
    r.add_argument("--max-frames", type=int, default=0, help="frames per cache, evenly spaced (0: all)")
    r.add_argument("--out", default="deploy/models/uavfuse-verifier.onnx")
    r.add_argument("--epochs", type=int, default=10)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--threads", type=int, default=2)
    r.add_argument("--attach", action="store_true", help="name the verifier in the detector's card")
    r.add_argument("--box-head", action="store_true",
                   help="also fit a box head (the label box relative to each crop's box; see refine_boxes)")
    v = sub.add_parser("evaluate", help="held-out metrics of an ONNX model")
    v.add_argument("--model", default="deploy/models/uavfuse-yolov3-tiny.onnx")
    v.add_argument("--data", default=None, help="held-out dataset dir (default: the run's eval set)")
    v.add_argument("--out-dir", default="runs/detector", help="where the default held-out set lives")
    v.add_argument("--frames", type=int, default=600)
    v.add_argument("--seed", type=int, default=1001)
    v.add_argument("--threads", type=int, default=2)
    v.add_argument("--real", default=None, metavar="DIR",
                   help="evaluate on labelled real videos (drone-videos layout) instead of rendered frames")
    v.add_argument("--cache", default=None, metavar="DIR",
                   help="evaluate on an imported cache ('detector import') with the real-footage report")
    v.add_argument("--split", default=None, help="whole-video split JSON (default: services/detector/splits/)")
    v.add_argument("--part", default="val", choices=["val", "tune", "train"], help="which videos of the split")
    v.add_argument("--every", type=int, default=5, help="every k-th frame of each real video")
    v.add_argument("--score", type=float, default=None, help="score threshold (default: the card's)")
    v.add_argument("--sweep", action="store_true",
                   help="real videos / caches: also sweep the score threshold 0.20-0.70 and name the lowest whose "
                        "false boxes per frame (centre-hit) are <= 0.05 (how the card's threshold is chosen, on tune videos)")
    v.add_argument("--pictures", default=None, metavar="DIR",
                   help="real videos: write hits.jpg and failures.jpg (drawn boxes) here")
    v.add_argument("--json", default=None, help="write the metrics here")
    v.add_argument("--update-card", action="store_true", help="store the metrics in the model card")


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    try:
        if args.action == "train":
            return _train(args)
        if args.action == "export":
            return _export(args)
        if args.action == "import":
            return _import(args)
        if args.action == "train-verifier":
            return _train_verifier(args)
        return _evaluate(args)
    except (FileNotFoundError, ValueError) as err:
        log.error("detector %s failed %s", args.action, kv(error=err))
        return FAILURE


def _train(args) -> int:
    import os

    # before torch loads: OpenMP threads that spin while another process holds a core slow a
    # 2-thread run down several-fold (measured: 110 -> 13 crops/s on the shared 2-core machine)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from services.detector.real_video import load_split
    from services.detector.train import TrainConfig, train

    cfg = TrainConfig(out_dir=args.out, train_frames=args.frames, train_seed=args.seed, eval_frames=args.eval_frames,
                      eval_seed=args.seed + 1000, backbone=args.backbone, epochs=args.epochs, batch=args.batch,
                      crop_px=args.crop, lr=args.lr, threads=args.threads, max_minutes=args.max_minutes,
                      real_root=args.real or "", real_every=args.real_every, extra_data=tuple(args.data),
                      init_onnx=args.init or "", render_modality=args.render_modality,
                      render_scenery=args.render_scenery, render_repeat=args.render_repeat,
                      data_scale=args.data_scale)
    if args.split:
        cfg.real_split = args.split
        cfg.real_sensor = load_split(args.split).get("sensor", "visible")  # visible or ir videos
    if args.backbone == "darknet53":
        cfg.widths = ()
    ckpt = train(cfg, resume=not args.fresh)
    log.info("trained %s", kv(checkpoint=ckpt))
    if args.no_eval:
        return OK
    from services.detector.evaluate import evaluate_checkpoint, evaluate_onnx

    if cfg.render_modality == "thermal":  # the held-out set is rendered thermal too (seed + 1000)
        from services.detector.export import export_onnx
        from services.detector.train import ensure_dataset

        export_onnx(ckpt, Path(args.out) / "eval_model.onnx")
        metrics = evaluate_onnx(Path(args.out) / "eval_model.onnx", ensure_dataset(cfg, "eval"), threads=cfg.threads)
    else:
        metrics = evaluate_checkpoint(ckpt, cfg)
    (Path(args.out) / "heldout_metrics.json").write_text(json.dumps(metrics, indent=1))
    log.info("held-out %s", kv(ap50_day_ge16=metrics["summary"]["ap50_day_ge16px"],
                               ap50_all=metrics["summary"]["ap50_all"]))
    return OK


def _export(args) -> int:
    from services.detector.export import export_onnx, quantise_int8, sensitive_nodes

    metrics = json.loads(Path(args.metrics).read_text()) if args.metrics else None
    card = export_onnx(args.checkpoint, args.out, metrics=metrics,
                       input_hw=tuple(args.input_hw) if args.input_hw else None, dynamic_hw=not args.static_input,
                       notes=args.notes)
    log.info("exported %s", kv(onnx=args.out, card=card))
    if args.int8:
        keep = [] if args.keep_float == "none" else sensitive_nodes(args.out, first=args.keep_float == "first+heads")
        q = quantise_int8(args.out, n_frames=args.calib_frames, calibrate_method=args.calib_method, exclude_nodes=keep,
                          calib_set=args.calib_set, percentile=args.calib_percentile, calib_seed=args.calib_seed,
                          percentile_tails=args.percentile_tails, bias_frames=args.bias_frames,
                          bias_seed=args.bias_seed)
        log.info("quantised %s", kv(onnx=q))
    return OK


def _evaluate(args) -> int:
    from services.detector.evaluate import evaluate_onnx, heldout_dir, update_card

    if args.real or args.cache:
        return _evaluate_real(args)
    data = Path(args.data) if args.data else heldout_dir(args.out_dir, args.frames, args.seed)
    metrics = evaluate_onnx(args.model, data, threads=args.threads)
    if args.json:
        Path(args.json).write_text(json.dumps(metrics, indent=1))
    if args.update_card:
        update_card(args.model, metrics)
    print(json.dumps(metrics["summary"], indent=1))
    return OK


def _evaluate_real(args) -> int:
    from services.camera.detector import OnnxDetector
    from services.detector.evaluate import update_card
    from services.detector.real_eval import collect_cache, collect_videos, real_metrics
    from services.detector.real_video import SPLIT_PATH, load_split

    det = OnnxDetector(args.model, threads=args.threads)
    thr = det.score_threshold if args.score is None else float(args.score)
    if args.cache:
        frames, timing = collect_cache(det, args.cache)
        source = {"cache": str(args.cache)}
    else:
        split_path = Path(args.split) if args.split else SPLIT_PATH
        root = Path(args.real)
        if not root.is_dir():
            raise FileNotFoundError(f"no real-video folder at {root}")
        split = load_split(split_path)
        frames, timing = collect_videos(det, root, split[args.part], sensor=split.get("sensor", "visible"),
                                        every=args.every, progress=log.info)
        source = {"split": str(split_path), "part": args.part, "every": args.every}
    metrics = {"model": Path(args.model).name, **source, **real_metrics(frames, list(det.classes), thr),
               "timing": timing}
    if args.sweep:
        from services.detector.real_eval import threshold_sweep

        metrics["threshold_sweep"] = threshold_sweep(frames, list(det.classes))
    if args.pictures and args.real:
        from services.detector.real_report import write_mosaics

        metrics["pictures"] = [str(p) for p in write_mosaics(frames, root, list(det.classes), thr, args.pictures,
                                                             sensor=split.get("sensor", "visible"))]
    if args.json:
        Path(args.json).write_text(json.dumps(metrics, indent=1))
    if args.update_card:
        key = ("cache_" if args.cache else f"real_{args.part}_") + ("int8" if "int8" in Path(args.model).name else "fp32")
        update_card(args.model, metrics, key)
    print(json.dumps({k: metrics[k] for k in ("agnostic_ap50", "agnostic_ap50_centre", "per_class_ap50_ge16",
                                              "at_threshold", "threshold_sweep") if k in metrics}, indent=1))
    return OK


def _train_verifier(args) -> int:
    import os

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from services.camera.detector import card_path_for
    from services.detector.verifier_train import VerifierConfig, train_verifier

    cfg = VerifierConfig(detector=args.detector, caches=tuple(args.cache), max_frames_per_cache=args.max_frames,
                         out=args.out, epochs=args.epochs, seed=args.seed, threads=args.threads,
                         box_head=args.box_head)
    out = train_verifier(cfg)
    log.info("verifier exported %s", kv(onnx=out))
    if args.attach:
        card_path = card_path_for(args.detector)
        if card_path.parent.resolve() != out.parent.resolve():
            raise ValueError(f"the verifier must sit beside the detector ({card_path.parent}) to be attached")
        card = json.loads(card_path.read_text())
        card["verifier"] = {"file": out.name}
        card_path.write_text(json.dumps(card, indent=1))
        log.info("verifier attached %s", kv(card=card_path))
    return OK


def _import(args) -> int:
    from services.detector.formats import import_dataset

    mapping = {}
    for item in args.map:
        name, sep, cls = item.partition("=")
        if not sep:
            raise ValueError(f"--map {item!r}: expected NAME=CLASS")
        mapping[name] = None if cls.lower() == "none" else cls
    out = import_dataset(args.source, args.out, split=args.split, mapping=mapping or None)
    log.info("imported %s", kv(source=args.source, cache=out))
    return OK
