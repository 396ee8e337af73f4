"""Train the radar classifier on simulated dwells and export it to ONNX (offline; needs torch).

    python -m services.radar_training.train [--train PART.pkl ...] [--calibration FILE.pkl] [--hidden 128]
        [--epochs 300] [--seed 1]

The recipe (CPU, minutes; the splits and their seeds are in :mod:`services.radar_training.splits`):

1. features of every detected dwell rebuilt from its raw micro-Doppler fields
   (:func:`sample_features`, :func:`services.radar.classifier.feature_vector`);
2. ``members`` MLPs (features -> hidden -> hidden -> 3, tanh; their mean logits) with the
   feature standardisation folded in, each trained with Adam on the ``train`` split less a
   15 % validation part that picks its epoch (lowest validation NLL, checked every 10 epochs). The MLP does not see the SNR
   feature (its column is zeroed): the SNR acts only through the temperature below, so the
   same micro-Doppler read at a weaker SNR is always less certain (an MLP that saw the SNR
   scored a strong signature more confidently at 7 dB than at 30 dB: out of its data);
3. a temperature per SNR band (``log T`` at the band centres, linear in between:
   :func:`services.radar_training.calibration.fit_band_temperature`) fitted on the
   ``calibration`` split, folded into the exported graph, so the ONNX model maps raw
   feature vectors to calibrated probabilities at every SNR.

The held-out ``grid`` and ``held_out_radar`` splits are never loaded here. torch is used
here only, never at runtime. A split file missing is simulated (and written).
"""

from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from services.radar.classifier import DEFAULT_MODEL_PATH, FEATURE_NAMES, feature_vector
from services.radar_training.calibration import (
    BAND_KNOTS_DB,
    band_log_temperature,
    expected_calibration_error,
    fit_band_temperature,
)

__all__ = ["CLASS_LIST", "sample_features", "train"]

CLASS_LIST = ("helicopter", "quadrotor", "bird")
I_SNR = FEATURE_NAMES.index("snr")


def sample_features(samples) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X (n, F) float32, y (n,), snr_db (n,)) of the detected samples, X rebuilt from ``Sample.raw``."""
    det = [s for s in samples if s.detected]
    X = np.stack([feature_vector(SimpleNamespace(**s.raw), s.raw["snr_db"]) for s in det]).astype(np.float32)
    y = np.array([CLASS_LIST.index(s.cls) for s in det])
    return X, y, np.array([s.snr_db for s in det])


def _load(path: str, split: str, seed: int | None = None) -> list:
    p = Path(path)
    if p.exists():
        return pickle.loads(p.read_bytes())
    from services.radar_training.splits import make_split

    samples = make_split(split, seed=seed)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(pickle.dumps(samples))
    return samples


def train(train_samples, calibration_samples, out: Path, seed: int = 1, hidden: int = 128,
          epochs: int = 300, members: int = 3) -> dict:
    """Fit, calibrate and export; returns the model card's figures (also written to ``out``'s .json)."""
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    X, y, _ = sample_features(train_samples)
    Xc, yc, snr_c = sample_features(calibration_samples)
    rng = np.random.default_rng(seed)
    idx = rng.permutation(len(y))
    n_val = int(0.15 * len(y))
    va, tr = idx[:n_val], idx[n_val:]
    mu = X[tr].mean(axis=0)
    sd = X[tr].std(axis=0) + 1e-3

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.mu = torch.nn.Parameter(torch.tensor(mu), requires_grad=False)
            self.sd = torch.nn.Parameter(torch.tensor(sd), requires_grad=False)
            self.knots_db = torch.nn.Parameter(torch.tensor(BAND_KNOTS_DB, dtype=torch.float32), requires_grad=False)
            self.log_t = torch.nn.Parameter(torch.zeros(len(BAND_KNOTS_DB)), requires_grad=False)
            # the SNR reaches the scores only through the temperature (module docstring)
            self.keep = torch.nn.Parameter(torch.tensor([0.0 if i == I_SNR else 1.0 for i in range(X.shape[1])]),
                                           requires_grad=False)
            self.bodies = torch.nn.ModuleList([
                torch.nn.Sequential(torch.nn.Linear(X.shape[1], hidden), torch.nn.Tanh(),
                                    torch.nn.Linear(hidden, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, 3))
                for _ in range(members)])

        def member_logits(self, i, x):
            return self.bodies[i]((x - self.mu) / self.sd * self.keep)

        def logits(self, x):  # the members' mean logits
            return torch.stack([self.member_logits(i, x) for i in range(members)]).mean(dim=0)

        def forward(self, x):
            # log T: linear between the knots, constant beyond (np.interp; the snr feature is dB / 30)
            k, v = self.knots_db, self.log_t
            w = torch.clamp((x[:, I_SNR: I_SNR + 1] * 30.0 - k[:-1]) / (k[1:] - k[:-1]), 0.0, 1.0)
            log_t = v[0] + (w * (v[1:] - v[:-1])).sum(dim=1, keepdim=True)
            return torch.softmax(self.logits(x) / torch.exp(log_t), dim=-1)

    net = Net()
    Xt, yt = torch.tensor(X[tr]), torch.tensor(y[tr])
    Xv, yv = torch.tensor(X[va]), torch.tensor(y[va])
    lossf = torch.nn.CrossEntropyLoss()
    chosen = []
    for i in range(members):  # each member from its own initialisation and batch order, stopped by validation NLL
        opt = torch.optim.Adam(net.bodies[i].parameters(), lr=2e-3, weight_decay=1e-4)
        best = (np.inf, None, 0)
        for ep in range(epochs):
            perm = torch.randperm(len(yt))
            for b in range(0, len(yt), 128):
                j = perm[b: b + 128]
                opt.zero_grad()
                loss = lossf(net.member_logits(i, Xt[j]), yt[j])
                loss.backward()
                opt.step()
            if ep % 10 == 9:
                with torch.no_grad():
                    v = float(lossf(net.member_logits(i, Xv), yv))
                if v < best[0]:
                    best = (v, {k: t.clone() for k, t in net.bodies[i].state_dict().items()}, ep + 1)
        net.bodies[i].load_state_dict(best[1])
        chosen.append(best[2])
    with torch.no_grad():
        val_nll = float(lossf(net.logits(Xv), yv))
        acc_val = float((net.logits(Xv).argmax(dim=1) == yv).float().mean())
        zc = net.logits(torch.tensor(Xc)).numpy()
    log_t = fit_band_temperature(zc, yc, snr_c)
    with torch.no_grad():
        net.log_t.copy_(torch.tensor(log_t, dtype=torch.float32))
        pc = net(torch.tensor(Xc)).numpy()
    # the graph's temperature is the fitted one (np.interp of the knots at the clipped snr feature)
    t_np = np.exp(band_log_temperature(log_t, np.clip(snr_c, -10, 60)))[:, None]
    pn = np.exp(zc / t_np - (zc / t_np).max(axis=1, keepdims=True))
    if not np.allclose(pc, pn / pn.sum(axis=1, keepdims=True), atol=1e-4):
        raise RuntimeError("the exported temperature differs from the fitted one")
    bands = [(-np.inf, 5), (5, 10), (10, 15), (15, 20), (20, 25), (25, np.inf)]
    ece_bands = {f"[{lo}, {hi})": expected_calibration_error(pc[(snr_c >= lo) & (snr_c < hi)],
                                                            yc[(snr_c >= lo) & (snr_c < hi)]) for lo, hi in bands}
    out.parent.mkdir(parents=True, exist_ok=True)
    net.eval()
    torch.onnx.export(net, torch.zeros(1, X.shape[1]), str(out), input_names=["features"], output_names=["probs"],
                      dynamic_axes={"features": {0: "n"}, "probs": {0: "n"}}, opset_version=17, dynamo=False)
    meta = {"features": list(FEATURE_NAMES), "classes": list(CLASS_LIST), "hidden": hidden, "seed": seed,
            "n_dwells_simulated": len(train_samples), "n_train": len(tr), "n_validation": int(n_val),
            "members": members, "epochs_chosen": chosen, "validation_nll": round(val_nll, 4), "validation_accuracy": round(acc_val, 4),
            "n_calibration": len(yc), "temperature_knots_db": list(BAND_KNOTS_DB),
            "log_temperature": [round(float(v), 4) for v in log_t],
            "calibration_accuracy": round(float((pc.argmax(axis=1) == yc).mean()), 4),
            "calibration_ece": round(expected_calibration_error(pc, yc), 4),
            "calibration_ece_per_band": {k: None if v is None else round(v, 4) for k, v in ece_bands.items()},
            # how certain the model is, band by band: the confidence falls with the SNR (tests check it)
            "calibration_mean_top_score_per_band": {
                f"[{lo}, {hi})": round(float(pc[(snr_c >= lo) & (snr_c < hi)].max(axis=1).mean()), 4)
                for lo, hi in bands if ((snr_c >= lo) & (snr_c < hi)).any()}}
    out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", nargs="+", default=None,
                    help="the train split's parts, one pickle per seed of splits.SPLITS, in its order (simulated if "
                         "missing; default runs/radar/train_SEED.pkl)")
    ap.add_argument("--calibration", default="runs/radar/calibration.pkl", help="calibration split pickle")
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--members", type=int, default=3, help="MLPs whose mean logits the model gives")
    ap.add_argument("--out", default=str(DEFAULT_MODEL_PATH))
    args = ap.parse_args()
    from services.radar_training.splits import SPLITS

    seeds = SPLITS["train"][0]
    files = args.train or [f"runs/radar/train_{sd}.pkl" for sd in seeds]
    parts = [_load(f, "train", sd) for f, sd in zip(files, seeds)]
    meta = train([s for part in parts for s in part], _load(args.calibration, "calibration"), Path(args.out),
                 args.seed, args.hidden, args.epochs, args.members)
    print(json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
