"""The independent numpy implementation of the monitoring model (reference/mm1.py, written from
the model document) against the document's golden values and against `emaprog simulate`, on every
output channel and sampling."""

import json
import sys

import numpy as np
import pytest
from cli_binary import ROOT

sys.path.insert(0, str(ROOT / "reference"))
import mm1  # noqa: E402

# Three seeded fault vectors inside [0, 1]^8 (shorts, eccentricity and gain drift all active).
RANDOM_K = np.random.default_rng(7).uniform(0.05, 0.95, (3, 8))
SAMPLING_FLAGS = {
    "point": "point", "window": "window", "window_rms": "window-rms", "hall": "hall",
    "window_hall": "window-hall",
}


@pytest.fixture(scope="module")
def reference():
    """One numpy simulation of the golden cases and the random vectors, every channel and
    sampling (the 50,000 steps are the cost: one call)."""
    golden = np.array([k for k, _ in mm1.GOLDEN.values()])
    return mm1.simulate_channels(np.vstack([golden, RANDOM_K]), mm1.CHANNELS, mm1.SAMPLINGS)


def test_the_golden_values_of_the_model_document(reference):
    # Section 5 prints them to 4 decimals and expects agreement to about 1e-4 A.
    for row, (name, (_, expected)) in enumerate(mm1.GOLDEN.items()):
        got = reference["point"]["i"][row][np.array(mm1.GOLDEN_SAMPLES) - 1]
        assert np.max(np.abs(got - expected)) < 1e-4, name


@pytest.mark.parametrize("sampling", list(SAMPLING_FLAGS))
def test_every_channel_agrees_with_emaprog_simulate(cli, reference, sampling):
    for j, k in enumerate(RANDOM_K):
        answer = json.loads(
            cli(
                "simulate", "--k", ",".join(repr(float(x)) for x in k),
                "--sampling", SAMPLING_FLAGS[sampling], "--channels", ",".join(mm1.CHANNELS),
                "--json",
            )
        )
        for channel in mm1.CHANNELS:
            ours = reference[sampling][channel][len(mm1.GOLDEN) + j]
            theirs = np.array(answer["channels"][channel])
            scale = np.sqrt(np.mean(theirs**2))
            gap = np.max(np.abs(ours - theirs))
            assert gap <= 1e-6 * scale, f"k #{j}, {channel}: {gap:.2e} against RMS {scale:.2e}"
