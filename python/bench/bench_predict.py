"""Model.predict from Python against the Rust batch path it calls, on the same signals, in one
process, on this machine. Prints one JSON object.

    python python/bench/bench_predict.py [--model DIR] [--rows 10000] [--repeats 30]

Without --model it makes one of the paper's shape (100 point samples -> 80 tanh -> k1..k5):
`emaprog dataset generate` draws the signals (uniform k1..k5 in [0.25, 0.75]) and `emaprog
train --method adam --epochs 1` gives weights of that shape (prediction's cost depends on the
shape, not on the weights). The `emaprog` binary is $EMAPROG_BIN or the one `cargo build -p
emaprog` makes. Each repeat times `Model.predict(X)` (the numpy conversion, the GIL release and
the output array included) and then `Model.rust_predict_seconds(X, 1)` (`ema_nn::Model::
predict_batch` on the same memory, timed inside Rust); `ratio_python_over_rust` is of the medians,
`ratio_of_minima` of the fastest calls (the better figure on a busy machine: see the load average).
"""

import argparse
import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

import emaprog

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "python" / "tests"))
from cli_binary import emaprog_binary  # noqa: E402  (the tests' way of finding the binary)


def cli(binary, *args):
    subprocess.run([str(binary), *map(str, args)], check=True, stdout=subprocess.DEVNULL)


def make_inputs(rows, workdir):
    binary = emaprog_binary()
    design = workdir / "design.toml"
    design.write_text(
        'faults = ["k1", "k2", "k3", "k4", "k5"]\nlo = 0.25\nhi = 0.75\nseed = 1\n'
        f'[[parts]]\nkind = "random"\ncount = {rows}\n'
    )
    data = workdir / "bench.parquet"
    cli(binary, "dataset", "generate", "--design", design, "--out", data)
    model = workdir / "model"
    cli(binary, "train", "--data", data, "--hidden", "80", "--method", "adam",
        "--epochs", "1", "--out", model)
    return model, data


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=pathlib.Path, help="a trained model folder")
    parser.add_argument("--data", type=pathlib.Path, help="a database its signals fit")
    parser.add_argument("--rows", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        if args.model is None:
            args.model, args.data = make_inputs(args.rows, pathlib.Path(tmp))
        model = emaprog.Model.load(args.model)
        if args.data is not None:
            X, _, _ = emaprog.read_dataset(args.data)
            X = np.resize(X, (args.rows, X.shape[1]))
        else:
            rng = np.random.default_rng(0)
            X = rng.standard_normal((args.rows, model.n_inputs))
    X = np.ascontiguousarray(X, dtype=np.float64)

    for _ in range(3):  # warm-up: thread pool, caches
        model.predict(X)
        model.rust_predict_seconds(X, 1)
    python_s, rust_s = [], []
    for _ in range(args.repeats):
        start = time.perf_counter()
        model.predict(X)
        python_s.append(time.perf_counter() - start)
        rust_s.extend(model.rust_predict_seconds(X, 1))

    py_median, rust_median = statistics.median(python_s), statistics.median(rust_s)
    print(json.dumps({
        "benchmark": "python_predict",
        "code_version": emaprog.code_version,
        "cpu": emaprog.cpu_model(),
        "threads": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "model": repr(model),
        "rows": X.shape[0],
        "repeats": args.repeats,
        "python_predict_s_median": py_median,
        "python_predict_s_min": min(python_s),
        "rust_predict_batch_s_median": rust_median,
        "rust_predict_batch_s_min": min(rust_s),
        "ratio_python_over_rust": py_median / rust_median,
        "ratio_of_minima": min(python_s) / min(rust_s),
        "load_average_1min": os.getloadavg()[0],
        "us_per_signal_python": py_median / X.shape[0] * 1e6,
    }, indent=2))


if __name__ == "__main__":
    main()
