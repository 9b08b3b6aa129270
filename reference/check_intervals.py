"""Checks a network's calibrated intervals and its error on signals of the independent simulator.

The signals come from `mm1.py` (numpy, written from the model document, not from the Rust
simulator), with k uniform in the network's training box and Gaussian noise of P % of each
signal's RMS added here with numpy; every estimate and interval comes from the public command
`emaprog identify --signal FILE --level L --noise-percent P --json`, one call per signal. For each
noise level and k it prints the coverage of the intervals, their mean width and the RMSE.

    python reference/check_intervals.py --model DIR --signals 2000 --noise-percent 0.5,1 \\
        [--emaprog target/release/emaprog] [--compare 5] [--json]

`--compare N` first simulates N of the fault vectors with `emaprog simulate` too and prints the
largest difference between the two simulators.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np

import mm1

K_NAMES = [f"k{j}" for j in range(1, 9)]


def load_identity(model_dir):
    """The training box, faults and sampling the model file records."""
    with open(os.path.join(model_dir, "model.json")) as f:
        identity = json.load(f)["data_identity"]
    channels = identity.get("channels", ["i"])
    if channels != ["i"]:
        sys.exit(f"this check simulates the pair current only; the model reads {channels}")
    if identity["command"] != {"kind": "step", "amplitude": mm1.STEP_COMMAND}:
        sys.exit(f"this check simulates the 0.1 rad step only; the model's command is {identity['command']}")
    return identity


def draw_faults(identity, count, rng):
    """Fault vectors: the model's faults uniform in its box, the others nominal."""
    k = np.tile(mm1.NOMINAL, (count, 1))
    for j, name in enumerate(identity["faults"]):
        column = K_NAMES.index(name)
        k[:, column] = rng.uniform(identity["lo"][j], identity["hi"][j], count)
    return k


def with_noise(signals, percent, rng):
    """Each signal plus white Gaussian noise of `percent` % of its own RMS."""
    rms = np.sqrt(np.mean(signals**2, axis=1, keepdims=True))
    return signals + rng.standard_normal(signals.shape) * (percent / 100.0) * rms


def identify(emaprog, model_dir, signal, level, percent, folder):
    """`emaprog identify`'s estimate and interval of one signal."""
    path = os.path.join(folder, "signal.csv")
    with open(path, "w") as f:
        f.write("t,current\n")
        for n, value in enumerate(signal, start=1):
            f.write(f"{n * mm1.DT_SAMPLE:.3f},{float(value)!r}\n")
    command = [emaprog, "identify", "--model", model_dir, "--signal", path,
               "--level", str(level), "--noise-percent", str(percent), "--json"]
    result = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(result.stdout)


def compare(emaprog, k, ours, sampling):
    """Largest |i_numpy − i_rust| (A) between `ours`, the numpy signals of `k`, and
    `emaprog simulate`'s."""
    worst = 0.0
    for row, levels in zip(ours, k):
        command = [emaprog, "simulate", "--k", ",".join(repr(float(x)) for x in levels),
                   "--sampling", sampling, "--json"]
        theirs = json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout)
        worst = max(worst, float(np.max(np.abs(row - np.array(theirs["current"])))))
    return worst


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, help="the trained network's folder")
    parser.add_argument("--signals", type=int, default=2000, help="signals per noise level")
    parser.add_argument("--noise-percent", default="0.5,1", help="noise levels, % of the RMS")
    parser.add_argument("--level", type=float, default=0.9, help="central probability")
    parser.add_argument("--seed", type=int, default=2026, help="numpy seed of faults and noise")
    parser.add_argument("--emaprog", default=shutil.which("emaprog") or "target/release/emaprog")
    parser.add_argument("--compare", type=int, default=0, help="signals also simulated by emaprog")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    if args.signals < 1:
        sys.exit("--signals must be at least 1")
    levels = [float(p) for p in args.noise_percent.split(",")]

    identity = load_identity(args.model)
    sampling = identity["sampling"]
    rng = np.random.default_rng(args.seed)
    k = draw_faults(identity, args.signals, rng)
    report = {"model": args.model, "signals": args.signals, "level": args.level, "seed": args.seed,
              "sampling": sampling, "simulator": "reference/mm1.py (numpy)", "noise_levels": []}
    clean = np.concatenate([mm1.simulate(k[s : s + 500], sampling) for s in range(0, len(k), 500)])
    if args.compare > 0:
        n = args.compare
        report["max_simulator_gap_a"] = compare(args.emaprog, k[:n], clean[:n], sampling)
    faults = identity["faults"]
    columns = [K_NAMES.index(name) for name in faults]
    with tempfile.TemporaryDirectory() as folder:
        for percent in levels:
            noisy = with_noise(clean, percent, rng)
            errors, inside, widths, calibrated = [], [], [], 0
            for signal, truth in zip(noisy, k[:, columns]):
                answer = identify(args.emaprog, args.model, signal, args.level, percent, folder)
                estimate = np.array([answer["k"][name] for name in faults])
                lo = np.array([answer["interval"][name]["lo"] for name in faults])
                hi = np.array([answer["interval"][name]["hi"] for name in faults])
                errors.append(estimate - truth)
                inside.append((lo <= truth) & (truth <= hi))
                widths.append(hi - lo)
                calibrated += bool(answer.get("calibrated"))
            errors, inside, widths = np.array(errors), np.array(inside), np.array(widths)
            report["noise_levels"].append({
                "noise_percent": percent,
                "faults": faults,
                "coverage": inside.mean(axis=0).tolist(),
                "mean_width": widths.mean(axis=0).tolist(),
                "rmse": np.sqrt((errors**2).mean(axis=0)).tolist(),
                "max_abs_error": np.abs(errors).max(axis=0).tolist(),
                "calibrated_answers": calibrated,
            })
    if args.json:
        print(json.dumps(report, indent=2))
        return
    if "max_simulator_gap_a" in report:
        print(f"largest |i_numpy - i_emaprog| over {args.compare} signals: {report['max_simulator_gap_a']:.2e} A")
    print(f"{args.signals} signals of the independent simulator per level, {100 * args.level:.0f} % intervals")
    print(f"{'noise %':>7}  {'k':<4} {'coverage':>9} {'width':>9} {'RMSE':>9}")
    for level in report["noise_levels"]:
        for j, name in enumerate(faults):
            print(f"{level['noise_percent']:>7}  {name:<4} {100 * level['coverage'][j]:>8.1f}% "
                  f"{level['mean_width'][j]:>9.5f} {level['rmse'][j]:>9.5f}")


if __name__ == "__main__":
    main()
