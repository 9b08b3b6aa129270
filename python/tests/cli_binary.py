"""Where the `emaprog` command line is: shared by the tests and bench/bench_predict.py."""

import json
import os
import pathlib
import subprocess

ROOT = pathlib.Path(__file__).resolve().parents[2]


def emaprog_binary():
    """Path of the `emaprog` binary: $EMAPROG_BIN, else the one `cargo build --profile test`
    makes: the optimised build `cargo test --workspace` has already made (so after it, as in
    .ci/test, this builds nothing)."""
    if os.environ.get("EMAPROG_BIN"):
        return pathlib.Path(os.environ["EMAPROG_BIN"])
    out = subprocess.run(
        [
            "cargo", "build", "--profile", "test", "-p", "emaprog", "--bin", "emaprog",
            "--message-format=json",
        ],
        cwd=ROOT,
        check=True,
        stdout=subprocess.PIPE,
    ).stdout
    for line in out.decode().splitlines():
        message = json.loads(line)
        if message.get("reason") == "compiler-artifact" and message.get("executable"):
            if message["target"]["name"] == "emaprog":
                return pathlib.Path(message["executable"])
    raise RuntimeError("cargo build did not report the emaprog binary")
