"""Shared fixtures: the `emaprog` command line (the reference the binding must agree with), a
small database it generates and a small network it trains, once per test session."""

import subprocess

import pytest
from cli_binary import emaprog_binary

# 160 signals over k1..k3 (Latin hypercube), the step command, point samples.
DESIGN = """\
faults = ["k1", "k2", "k3"]
lo = 0.25
hi = 0.75
seed = 3
[[parts]]
kind = "lhs"
count = 160
"""


@pytest.fixture(scope="session")
def cli():
    """Runs `emaprog ARGS...` and returns its stdout; fails the test on a non-zero exit."""
    binary = emaprog_binary()

    def run(*args):
        done = subprocess.run(
            [str(binary), *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        assert done.returncode == 0, done.stderr.decode()
        return done.stdout.decode()

    return run


@pytest.fixture(scope="session")
def database(cli, tmp_path_factory):
    """A 160-row database written by `emaprog dataset generate`."""
    folder = tmp_path_factory.mktemp("data")
    design = folder / "design.toml"
    design.write_text(DESIGN)
    path = folder / "small.parquet"
    cli("dataset", "generate", "--design", design, "--out", path)
    return path


@pytest.fixture(scope="session")
def model_dir(cli, database, tmp_path_factory):
    """A k1..k3 network (4 hidden neurons, 3 LM epochs) trained by `emaprog train`."""
    out = tmp_path_factory.mktemp("model") / "net"
    cli("train", "--data", database, "--hidden", "4", "--epochs", "3", "--out", out)
    return out
