"""Where a network's error under measurement noise comes from: inside or outside the signals' span.

White noise reaches every input direction alike, but the signals of the training box span only a
few of them. This check asks whether a network lets through the noise of directions the signals
never take (which principal-component inputs or more noisy training copies could remove) or
whether its error under noise comes from the directions that carry the faults. It simulates
signals with the independent simulator `mm1.py` (k uniform in the model's box), finds the
principal axes of the network's scaled inputs over them, and prints each k's RMSE with the noise
whole, kept to the first m axes, and kept to the others; with `--bound-points P`, also the
Cramér–Rao bound's RMS over P random fault vectors when only the first m axes are measured
(finite-difference sensitivities from mm1.py), the price of principal-component inputs. The
network is evaluated here in numpy from its `model.safetensors` and `model.json`, not by emaprog.

    python reference/noise_subspace.py --model DIR [--signals 2000] [--noise-percent 1] \\
        [--axes 20,40,60] [--bound-points 40] [--seed 0]
"""

import argparse
import json
import os
import struct

import numpy as np

from check_intervals import K_NAMES, draw_faults, load_identity
import mm1


def load_network(model_dir):
    """The network as a function of raw signals (rows) to k (rows), from its saved files."""
    with open(os.path.join(model_dir, "model.json")) as f:
        model = json.load(f)
    if model.get("format") != "ema-nn/shallow-tanh":
        raise SystemExit(f"{model_dir}: not a shallow tanh network")
    noise = (model.get("data_identity") or {}).get("noise_augmentation") or {}
    if noise.get("level_input"):
        raise SystemExit(f"{model_dir}: the network reads the noise level as an input; "
                         "this script reads networks of the signal alone")
    with open(os.path.join(model_dir, model["weights_file"]), "rb") as f:
        raw = f.read()
    (length,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + length])
    weights = {}
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        begin, end = entry["data_offsets"]
        block = raw[8 + length + begin : 8 + length + end]
        weights[name] = np.frombuffer(block, dtype="<f8").reshape(entry["shape"])
    inputs, targets = model["input_scaling"], model["target_scaling"]

    def scale(x):
        return (x - np.array(inputs["x_offset"])) * np.array(inputs["gain"]) - 1.0

    def predict(x):
        hidden = np.tanh(scale(x) @ weights["w1"].T + weights["b1"])
        y = hidden @ weights["w2"].T + weights["b2"]
        return (y + 1.0) / np.array(targets["gain"]) + np.array(targets["x_offset"])

    return predict, np.array(inputs["gain"])


def fault_columns(identity):
    """The columns of the model's faults in an 8-column fault vector."""
    return [K_NAMES.index(name) for name in identity["faults"]]


def rmse(estimate, truth):
    return np.sqrt(np.mean((estimate - truth) ** 2, axis=0))


def sensitivities(identity, k, step=0.005):
    """The signals of the fault vectors `k` (rows) and their derivatives by each of the model's
    faults (central differences of mm1.py): shapes (B, samples) and (B, samples, faults)."""
    columns = fault_columns(identity)
    shifted = [k]
    for c in columns:
        for sign in (1.0, -1.0):
            moved = k.copy()
            moved[:, c] += sign * step
            shifted.append(moved)
    signals = mm1.simulate(np.vstack(shifted), identity["sampling"])
    n = len(k)
    up = [signals[n * (1 + 2 * j) : n * (2 + 2 * j)] for j in range(len(columns))]
    down = [signals[n * (2 + 2 * j) : n * (3 + 2 * j)] for j in range(len(columns))]
    return signals[:n], np.stack([(u - d) / (2 * step) for u, d in zip(up, down)], axis=2)


def bound_on_axes(signals, derivatives, percent, gain, axes):
    """The Cramér–Rao bound's RMS over the signals per fault when only the scaled signals'
    coordinates on `axes` (columns) are measured, with white noise of `percent` % of each
    signal's RMS."""
    variances = []
    for signal, derivative in zip(signals, derivatives):
        sigma = (percent / 100.0) * np.sqrt(np.mean(signal**2)) * gain
        seen = axes.T @ (derivative * gain[:, None])
        noise = (axes.T * sigma**2) @ axes
        fisher = seen.T @ np.linalg.solve(noise, seen)
        variances.append(np.diag(np.linalg.inv(fisher)))
    return np.sqrt(np.mean(variances, axis=0))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--signals", type=int, default=2000)
    parser.add_argument("--noise-percent", type=float, default=1.0)
    parser.add_argument("--axes", default="20,40,60")
    parser.add_argument("--bound-points", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    identity = load_identity(args.model)
    if identity["sampling"] not in mm1.SAMPLINGS:
        raise SystemExit(f"sampling {identity['sampling']} is not one mm1.py simulates")
    predict, gain = load_network(args.model)
    rng = np.random.default_rng(args.seed)
    k = draw_faults(identity, args.signals, rng)
    columns = fault_columns(identity)
    truth = k[:, columns]
    clean = mm1.simulate(k, identity["sampling"])
    rms = np.sqrt(np.mean(clean**2, axis=1, keepdims=True))
    noise = rng.standard_normal(clean.shape) * (args.noise_percent / 100.0) * rms

    # Principal axes in the network's own input units, where its first layer sees the noise.
    scaled_noise = noise * gain
    _, axes = np.linalg.eigh(np.cov((clean * gain).T))
    axes = axes[:, ::-1]

    names = identity["faults"]
    print(f"{args.signals} signals of mm1.py, noise {args.noise_percent} % of each signal's RMS")
    print("noise".ljust(28) + "".join(n.rjust(9) for n in names))

    def row(label, estimate):
        print(label.ljust(28) + "".join(f"{v:9.5f}" for v in rmse(estimate, truth)))

    row("none", predict(clean))
    row("whole", predict(clean + noise))
    for m in [int(a) for a in args.axes.split(",")]:
        inside = (scaled_noise @ axes[:, :m] @ axes[:, :m].T) / gain
        row(f"on the first {m} axes only", predict(clean + inside))
        row(f"on the other {clean.shape[1] - m} only", predict(clean + noise - inside))
    if args.bound_points:
        # mm1.py takes k in [0, 1] only, and a central difference needs a step either side.
        points = draw_faults(identity, args.bound_points, rng)
        points[:, columns] = np.clip(points[:, columns], 0.005, 0.995)
        signals, derivatives = sensitivities(identity, points)
        whole = bound_on_axes(signals, derivatives, args.noise_percent, gain, axes)
        print(f"Cramér–Rao RMS over {args.bound_points} points, measuring the first m axes (× all)")
        for m in [int(a) for a in args.axes.split(",")]:
            bound = bound_on_axes(signals, derivatives, args.noise_percent, gain, axes[:, :m])
            print(f"first {m} axes".ljust(28) + "".join(f"{v:9.5f}" for v in bound)
                  + "   " + " ".join(f"{b / w:.3f}" for b, w in zip(bound, whole)))
        print("all axes".ljust(28) + "".join(f"{v:9.5f}" for v in whole))


if __name__ == "__main__":
    main()
