"""`emaprog export --format onnx`: the ONNX model, run by onnxruntime in float32, agrees with
`emaprog identify` to 1e-5 on 1,000 signals.

Needs numpy and onnxruntime (`pip install onnxruntime numpy pytest`) and fails, rather than
skips, without them. The emaprog binary is `$EMAPROG_BIN`, else the one
`cargo build -p emaprog --bin emaprog` builds.
"""

import concurrent.futures
import json
import os
import subprocess

import pytest
from cli_binary import emaprog_binary

try:
    import numpy as np
    import onnxruntime as ort
except ImportError as error:  # a missing dependency is a failure, never a skip
    raise ImportError(
        f"{error}: this test needs numpy and onnxruntime (pip install onnxruntime numpy pytest)"
    ) from error

SIGNALS = 1000
TOLERANCE = 1e-5
DESIGN = 'faults = ["k1", "k2", "k3"]\n[[parts]]\nkind = "lhs"\ncount = 120\n'


def run(binary: str, *args: str) -> str:
    done = subprocess.run([binary, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert done.returncode == 0, f"emaprog {' '.join(args)}: {done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """A k1..k3 network trained by the command line; 1,000 signals (50 simulations with 1%
    noise, every tenth scaled by 1.1 to leave the training range) and identify's k for each."""
    binary = str(emaprog_binary())
    tmp = tmp_path_factory.mktemp("export-onnx")
    (tmp / "design.toml").write_text(DESIGN)
    run(binary, "dataset", "generate", "--design", str(tmp / "design.toml"), "--out", str(tmp / "db.parquet"))
    model = tmp / "model"
    run(binary, "train", "--data", str(tmp / "db.parquet"), "--hidden", "10", "--epochs", "8", "--out", str(model))

    rng = np.random.default_rng(16)
    bases = []
    for _ in range(50):
        k = [*rng.uniform(0.2, 0.8, 3), 0, 0, 0, 0.5, 0.5]
        out = json.loads(run(binary, "simulate", "--k", ",".join(repr(float(v)) for v in k), "--json"))
        bases.append(out["current"])
    bases = np.array(bases)
    signals = bases[rng.integers(0, len(bases), SIGNALS)]
    signals = signals + rng.normal(0.0, 0.01, signals.shape) * np.sqrt(np.mean(signals**2, axis=1, keepdims=True))
    signals[::10] *= 1.1

    names = json.loads((model / "model.json").read_text())["output_names"]

    def identify(index: int) -> list:
        path = tmp / f"signal{index}.csv"
        path.write_text("current\n" + "\n".join(repr(float(v)) for v in signals[index]) + "\n")
        out = json.loads(run(binary, "identify", "--model", str(model), "--signal", str(path), "--json"))
        return [out["k"][name] for name in names]

    with concurrent.futures.ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        reference = np.array(list(pool.map(identify, range(SIGNALS))))

    onnx_path = tmp / "model.onnx"
    run(binary, "export", "--model", str(model), "--format", "onnx", "--out", str(onnx_path))
    return {"onnx": onnx_path, "signals": signals, "reference": reference, "names": names}


def test_onnx_agrees_with_identify_on_1000_signals(case):
    session = ort.InferenceSession(str(case["onnx"]), providers=["CPUExecutionProvider"])
    (k,) = session.run(None, {"signal": case["signals"].astype(np.float32)})
    assert k.shape == case["reference"].shape == (SIGNALS, len(case["names"]))
    diff = float(np.max(np.abs(k.astype(np.float64) - case["reference"])))
    print(f"ONNX export vs emaprog identify on {SIGNALS} signals: max |diff| = {diff:.3e}")
    assert diff <= TOLERANCE, f"max |diff| {diff:.3e} > {TOLERANCE}"


def test_onnx_declares_its_interface(case):
    session = ort.InferenceSession(str(case["onnx"]), providers=["CPUExecutionProvider"])
    (signal,) = session.get_inputs()
    (k,) = session.get_outputs()
    assert (signal.name, signal.type, signal.shape) == ("signal", "tensor(float)", ["N", 100])
    assert (k.name, k.type, k.shape) == ("k", "tensor(float)", ["N", len(case["names"])])
    meta = session.get_modelmeta()
    assert meta.producer_name == "emaprog"
    assert meta.custom_metadata_map["output_names"] == ",".join(case["names"])
