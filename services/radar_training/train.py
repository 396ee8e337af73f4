"""Train the radar classifier on simulated dwells and export it to ONNX (offline; needs torch).

    python -m services.radar_training.train [--n 3000] [--seed 1] [--random-radars 0.5] [--cache FILE.pkl]

A small MLP (features -> 32 -> 32 -> 3) with the feature standardisation and a
calibration temperature folded into the exported graph, so the ONNX model maps raw
feature vectors (:func:`services.radar.classifier.feature_vector`) to probabilities.
80 % of the samples train, 20 % (never seen by the optimiser) fit the temperature by
minimising their negative log-likelihood. The evaluation set of ``tests/benchmarks/radar.py``
uses another seed and is never trained on. torch is used here only, never at runtime.
"""

from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path

import numpy as np

from services.radar.classifier import DEFAULT_MODEL_PATH, FEATURE_NAMES

CLASS_LIST = ("helicopter", "quadrotor", "bird")


def _arrays(samples):
    X = np.stack([s.features for s in samples if s.detected]).astype(np.float32)
    y = np.array([CLASS_LIST.index(s.cls) for s in samples if s.detected])
    snr = np.array([s.snr_db for s in samples if s.detected])
    return X, y, snr


def train(samples, out: Path, seed: int = 0, epochs: int = 400) -> dict:
    import torch

    torch.manual_seed(seed)
    X, y, _snr = _arrays(samples)
    rng = np.random.default_rng(seed)
    idx = rng.permutation(len(y))
    n_val = len(y) // 5
    va, tr = idx[:n_val], idx[n_val:]
    mu = X[tr].mean(axis=0)
    sd = X[tr].std(axis=0) + 1e-3

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.mu = torch.nn.Parameter(torch.tensor(mu), requires_grad=False)
            self.sd = torch.nn.Parameter(torch.tensor(sd), requires_grad=False)
            self.log_t = torch.nn.Parameter(torch.zeros(()), requires_grad=False)
            self.body = torch.nn.Sequential(torch.nn.Linear(X.shape[1], 32), torch.nn.Tanh(),
                                            torch.nn.Linear(32, 32), torch.nn.Tanh(), torch.nn.Linear(32, 3))

        def logits(self, x):
            return self.body((x - self.mu) / self.sd)

        def forward(self, x):
            return torch.softmax(self.logits(x) / torch.exp(self.log_t), dim=-1)

    net = Net()
    opt = torch.optim.Adam(net.body.parameters(), lr=3e-3, weight_decay=1e-4)
    Xt, yt = torch.tensor(X[tr]), torch.tensor(y[tr])
    lossf = torch.nn.CrossEntropyLoss()
    for _ in range(epochs):
        perm = torch.randperm(len(yt))
        for b in range(0, len(yt), 128):
            j = perm[b: b + 128]
            opt.zero_grad()
            loss = lossf(net.logits(Xt[j]), yt[j])
            loss.backward()
            opt.step()
    # temperature on the held-out validation split
    with torch.no_grad():
        lv = net.logits(torch.tensor(X[va]))
        yv = torch.tensor(y[va])
        grid = np.linspace(-1.0, 1.5, 101)
        nll = [float(lossf(lv / np.exp(g), yv)) for g in grid]
        net.log_t.fill_(float(grid[int(np.argmin(nll))]))
        acc_val = float((lv.argmax(dim=1) == yv).float().mean())
    out.parent.mkdir(parents=True, exist_ok=True)
    net.eval()
    torch.onnx.export(net, torch.zeros(1, X.shape[1]), str(out), input_names=["features"], output_names=["probs"],
                      dynamic_axes={"features": {0: "n"}, "probs": {0: "n"}}, opset_version=17, dynamo=False)
    meta = {"features": list(FEATURE_NAMES), "classes": list(CLASS_LIST), "n_train": len(tr),
            "n_dwells_simulated": len(samples),
            "n_validation": int(n_val), "temperature": float(np.exp(float(net.log_t))),
            "validation_accuracy": acc_val, "seed": seed}
    out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--random-radars", type=float, default=0.5,
                    help="share of dwells on randomly drawn radars (services.radar_training.radars)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cache", help="pickle of samples (written if missing)")
    ap.add_argument("--out", default=str(DEFAULT_MODEL_PATH))
    args = ap.parse_args()
    if args.cache and Path(args.cache).exists():
        samples = pickle.loads(Path(args.cache).read_bytes())
    else:
        from common.config import load_site
        from services.radar_training.dataset import make_dataset

        root = Path(__file__).resolve().parents[2] / "deploy" / "sites"
        sp, sd = load_site(root / "paper.toml"), load_site(root / "demo.toml")
        samples = make_dataset([(sp, sp.radar("rad0")), (sd, sd.radar("west-radar"))], args.n, args.seed,
                               random_radars=args.random_radars)
        if args.cache:
            Path(args.cache).write_bytes(pickle.dumps(samples))
    print(json.dumps(train(samples, Path(args.out), seed=args.seed), indent=2))


if __name__ == "__main__":
    main()
