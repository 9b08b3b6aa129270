"""`import emaprog` against the `emaprog` command line: the same library path, the same numbers,
and a ValueError with a clear message for every bad input."""

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

import emaprog

NOMINAL = [0, 0, 0, 0, 0, 0, 0.5, 0.5]
SOME_K = [0.3, 0.5, 0.72, 0, 0, 0, 0.5, 0.5]


def k_arg(k):
    return ",".join(map(repr, k))


# --- simulate ----------------------------------------------------------------------------------


def test_simulate_gives_the_cli_current_bit_for_bit(cli):
    for k in (NOMINAL, SOME_K):
        current = emaprog.simulate(k)
        expected = json.loads(cli("simulate", "--k", k_arg(k), "--json"))["current"]
        assert current.shape == (100,) and current.dtype == np.float64
        assert current.tolist() == expected


def test_simulate_takes_the_cli_settings(cli):
    k = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.4, 0.6]
    got = emaprog.simulate(
        k,
        command="sine",
        sampling="window-rms",
        channels=["i_a", "omega_m"],
        dt_sample=0.01,
        noise=0.05,
        seed=4,
    )
    out = json.loads(
        cli(
            "simulate", "--k", k_arg(k), "--command", "sine", "--sampling", "window-rms",
            "--channels", "i_a,omega_m", "--dt-sample", "0.01", "--noise", "0.05",
            "--seed", "4", "--json",
        )
    )
    assert got.shape == (2, 50)
    assert got[0].tolist() == out["channels"]["i_a"]
    assert got[1].tolist() == out["channels"]["omega_m"]
    # The same channels as a string, `window_rms` in the library's spelling.
    again = emaprog.simulate(
        k, command="sine", sampling="window_rms", channels="i_a,omega_m", dt_sample=0.01,
        noise=0.05, seed=4,
    )
    assert np.array_equal(got, again)


def test_simulate_takes_some_faults_by_name():
    by_name = emaprog.simulate({"k1": 0.3, "k2": 0.5, "k3": 0.72})
    assert np.array_equal(by_name, emaprog.simulate(SOME_K))
    assert np.array_equal(emaprog.simulate({}), emaprog.simulate(NOMINAL))
    assert np.array_equal(emaprog.simulate(np.array(SOME_K)), emaprog.simulate(SOME_K))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(k=[0.1] * 7), "8"),
        (dict(k=[0, 0, 1.5, 0, 0, 0, 0.5, 0.5]), "k3"),
        (dict(k=[0, 0, float("nan"), 0, 0, 0, 0.5, 0.5]), "k3"),
        (dict(k={"k9": 0.2}), "k9"),
        (dict(k={"k1": "a lot"}), "k1"),
        (dict(k="0,0,0,0,0,0,0.5,0.5"), "sequence of numbers"),
        (dict(k=NOMINAL, command="ramp"), "step, sine"),
        (dict(k=NOMINAL, sampling="mean"), "point, window, window-rms"),
        (dict(k=NOMINAL, channels=["i_d"]), "i_d"),
        (dict(k=NOMINAL, channels=["i_a", "i_a"]), "i_a"),
        (dict(k=NOMINAL, channels=[]), "channel"),
        (dict(k=NOMINAL, noise=-1.0), "noise -1"),
        (dict(k=NOMINAL, dt_sample=0.003), "dt_sample"),
    ],
)
def test_simulate_refuses_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        emaprog.simulate(**kwargs)


# --- read_dataset ------------------------------------------------------------------------------


def test_read_dataset_gives_the_parquet_files_numbers(database, cli):
    X, Y, meta = emaprog.read_dataset(database)
    table = pq.read_table(database)
    signal_columns = [c for c in table.column_names if c.startswith("i_")]
    assert X.shape == (160, 100) and Y.shape == (160, 3)
    assert meta["columns"] == signal_columns
    assert np.array_equal(X, np.column_stack([table[c].to_numpy() for c in signal_columns]))
    assert meta["faults"] == ["k1", "k2", "k3"]
    assert np.array_equal(Y, np.column_stack([table[c].to_numpy() for c in meta["faults"]]))
    assert np.array_equal(meta["index"], table["index"].to_numpy())
    stored = {
        k.decode(): v.decode()
        for k, v in pq.read_metadata(database).metadata.items()
        if k.startswith(b"emaprog.")
    }
    assert meta["metadata"] == stored
    assert meta["channels"] == ["i"]
    assert meta["sample_times"][0] == pytest.approx(0.005)
    info = json.loads(cli("dataset", "info", database, "--json"))
    assert info["rows"] == len(X) and info["metadata"] == stored


def test_read_dataset_refuses_what_is_not_a_database(tmp_path):
    with pytest.raises(ValueError, match="nonexistent"):
        emaprog.read_dataset(tmp_path / "nonexistent.parquet")
    bogus = tmp_path / "bogus.parquet"
    bogus.write_bytes(b"not parquet at all")
    with pytest.raises(ValueError, match="bogus.parquet"):
        emaprog.read_dataset(bogus)


# --- Model -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def model(model_dir):
    return emaprog.Model.load(model_dir)


def write_csv(path, signal):
    path.write_text("current\n" + "\n".join(map(repr, signal.tolist())) + "\n")
    return path


def without_timings(report):
    return {k: v for k, v in report.items() if k not in ("latency_us", "seconds")}


def test_model_describes_itself(model):
    assert model.output_names == ["k1", "k2", "k3"]
    assert model.n_inputs == 100 and model.channels == ["i"] and model.sampling == "point"
    assert "4 hidden" in repr(model)


def test_identify_returns_the_clis_json(model, model_dir, cli, tmp_path):
    signal = emaprog.simulate({"k1": 0.3, "k2": 0.5, "k3": 0.72})
    # The second signal, ten times the current of any training signal, draws a warning.
    for n, signal in enumerate((signal, 10 * signal)):
        path = write_csv(tmp_path / f"signal{n}.csv", signal)
        expected = json.loads(
            cli("identify", "--model", model_dir, "--signal", path, "--json")
        )
        from_file = model.identify(str(path))
        from_array = model.identify(signal, latency_repeats=10)
        assert set(from_file) == set(expected)
        assert without_timings(from_file) == without_timings(expected)
        assert without_timings(from_array) == without_timings(expected)
        assert from_file["latency_us"] > 0 and from_file["seconds"] > 0
    assert [w["kind"] for w in expected["warnings"]][:1] == ["input_outside_training_range"]


def test_identify_gives_the_calibrated_intervals_of_the_cli(model_dir, cli, tmp_path):
    calibrated = tmp_path / "calibrated"
    shutil.copytree(model_dir, calibrated)
    cli("calibrate", "--model", calibrated, "--signals", "200", "--noise-percent", "0,1")
    signal = emaprog.simulate({"k1": 0.3, "k2": 0.5, "k3": 0.72})
    path = write_csv(tmp_path / "signal.csv", signal)
    expected = json.loads(
        cli("identify", "--model", calibrated, "--signal", path, "--json", "--noise-percent", "0.5",
            "--level", "0.8")
    )
    got = emaprog.Model.load(str(calibrated)).identify(signal, noise_percent=0.5, level=0.8)
    assert without_timings(got) == without_timings(expected)
    assert got["calibrated"] and got["level"] == 0.8
    for k, value in got["k"].items():
        assert got["interval"][k]["lo"] < value < got["interval"][k]["hi"]
        assert got["std"][k] > 0


def test_identify_by_a_model_based_fit_matches_the_cli(model, model_dir, cli, tmp_path):
    signal = emaprog.simulate({"k1": 0.3, "k2": 0.5, "k3": 0.72})
    path = write_csv(tmp_path / "fit.csv", signal)
    args = ["--method", "pso", "--budget", "200", "--seed", "2", "--box", "0.2,0.8"]
    expected = json.loads(
        cli("identify", "--model", model_dir, "--signal", path, "--json", *args)
    )
    got = model.identify(signal, method="pso", budget=200, seed=2, box=(0.2, 0.8))
    assert without_timings(got) == without_timings(expected)
    assert got["simulations"] <= 200


def test_predict_matches_identify(model, database):
    X, _, _ = emaprog.read_dataset(database)
    K = model.predict(X)
    assert K.shape == (len(X), 3) and K.dtype == np.float64
    for row in (0, 17, 159):
        one = model.identify(X[row], latency_repeats=1)["k"]
        assert K[row] == pytest.approx([one["k1"], one["k2"], one["k3"]], rel=1e-12, abs=1e-12)
    # Any float array-like, any memory layout, gives the same answer.
    assert np.array_equal(model.predict(np.asfortranarray(X)), K)
    assert np.array_equal(model.predict(X.astype(np.float32)), model.predict(X.astype(np.float32).astype(np.float64)))
    assert np.array_equal(model.predict(X[:5].tolist()), K[:5])
    assert model.predict(np.empty((0, 100))).shape == (0, 3)


@pytest.mark.parametrize(
    "X, message",
    [
        (np.zeros(100), "2-D"),
        (np.zeros((2, 2, 100)), "2-D"),
        (np.zeros((3, 99)), "99 columns"),
        (np.zeros((3, 101)), "reads 100"),
        ([["a"] * 100], "not an array of numbers"),
    ],
)
def test_predict_refuses_arrays_of_another_shape(model, X, message):
    with pytest.raises(ValueError, match=message):
        model.predict(X)


@pytest.mark.parametrize(
    "signal, kwargs, message",
    [
        (np.zeros(60), {}, "60 samples"),
        (np.zeros((1, 100)), {}, "1-D"),
        (np.r_[np.zeros(7), np.nan, np.zeros(92)], {}, "sample 7"),
        ("/nonexistent/signal.csv", {}, "cannot read"),
        (np.zeros(100), {"method": "guess"}, "net, de, pso, net\\+refine"),
        (np.zeros(100), {"faults": ["k11"]}, "k11"),
        (np.zeros(100), {"method": "de", "box": (0.8, 0.2)}, "interval"),
        (np.zeros(100), {"method": "net+refine", "fit_tolerance": -1.0}, "fit_tolerance"),
    ],
)
def test_identify_refuses_bad_input(model, signal, kwargs, message):
    with pytest.raises(ValueError, match=message):
        model.identify(signal, **kwargs)


def test_load_refuses_what_is_not_a_model(tmp_path, model_dir):
    with pytest.raises(ValueError, match="nonexistent"):
        emaprog.Model.load(tmp_path / "nonexistent")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "model.json").write_text((model_dir / "model.json").read_text())
    (broken / "model.safetensors").write_bytes(b"\0" * 64)
    with pytest.raises(ValueError, match="SHA-256|checksum|sha256"):
        emaprog.Model.load(broken)


def test_a_network_that_reads_the_noise_level_answers_at_the_declared_one(cli, database, tmp_path):
    out = tmp_path / "level"
    cli("train", "--data", database, "--hidden", "4", "--epochs", "3", "--out", out,
        "--noise-percent", "0,0.5,1", "--noise-level-input")
    signal = emaprog.simulate({"k1": 0.3, "k2": 0.5, "k3": 0.72})
    path = write_csv(tmp_path / "signal.csv", signal)
    with pytest.raises(ValueError, match="--noise-percent"):
        emaprog.Model.load(str(out)).predict(signal[None, :])
    at_half = emaprog.Model.load(str(out), noise_percent=0.5)
    assert at_half.n_inputs == 100
    expected = json.loads(
        cli("identify", "--model", out, "--signal", path, "--json", "--noise-percent", "0.5")
    )
    k = at_half.predict(signal[None, :])[0]
    assert k == pytest.approx([expected["k"][n] for n in ("k1", "k2", "k3")], rel=1e-12, abs=1e-12)
    assert without_timings(at_half.identify(signal)) == without_timings(expected)
