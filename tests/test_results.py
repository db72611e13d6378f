"""Results as other tools read them: 64-bit integers, String and Binary values exact in
results.csv (read by Python's csv module) and results.parquet (read by pyarrow); a long run's
rows through a bounded buffer, all of them; plots that draw every stretch's extremes."""
from __future__ import annotations

import csv
import math

import fmpy
import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.core import master, results
from cosim.files import system
from cosim.cli import main
from cosim.core.results import Results, decimated, open_results

INT64 = 9007199254740993        # 2**53 + 1: the first integer a float64 rounds
UINT64_MAX = 2 ** 64 - 1
TEXT = 'a "quoted", text\nwith a line break'
BLOB = bytes([0, 255, 16])


@pytest.fixture
def feedthrough(reference_fmus):
    return next(p for p in reference_fmus if p.parent.name == "fmi3" and p.stem == "Feedthrough")


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_64_bit_integers_strings_and_binaries_reach_the_results_exactly(feedthrough, tmp_path, capsys, fmt):
    out = tmp_path / "o"
    code = main(["run", str(feedthrough), "--start-values", f"Int64_input={INT64}",
                 f"UInt64_input={UINT64_MAX}", f"String_input={TEXT}", f"Binary_input={BLOB.hex()}",
                 "--record", "Int64_output", "UInt64_output", "String_output", "Binary_output",
                 "--stop-time", "0.1", "--step", "0.05", "--format", fmt, "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    theirs = fmpy.simulate_fmu(str(feedthrough), stop_time=0.1, output_interval=0.05,
                               start_values={"Int64_input": INT64, "UInt64_input": UINT64_MAX},
                               output=["Int64_output", "UInt64_output"])
    assert [int(v) for v in theirs["Int64_output"]] == [INT64] * 3  # FMPy keeps them exact too
    assert [int(v) for v in theirs["UInt64_output"]] == [UINT64_MAX] * 3
    if fmt == "csv":
        with open(out / "results.csv", newline="") as f:
            table = list(csv.reader(f))  # the standard library's reader, not ours
        assert table[0] == ["time", "Int64_output", "UInt64_output", "String_output", "Binary_output"]
        columns = list(zip(*table[1:]))
        ints, uints = [int(v) for v in columns[1]], [int(v) for v in columns[2]]
        texts, blobs = list(columns[3]), [bytes.fromhex(v) for v in columns[4]]
    else:
        table = pq.read_table(out / "results.parquet")
        ints, uints = table.column("Int64_output").to_pylist(), table.column("UInt64_output").to_pylist()
        texts, blobs = table.column("String_output").to_pylist(), table.column("Binary_output").to_pylist()
    assert ints == [int(v) for v in theirs["Int64_output"]]
    assert uints == [int(v) for v in theirs["UInt64_output"]]
    assert texts == [TEXT] * 3 and blobs == [BLOB] * 3  # Feedthrough: each output is its input
    ours = open_results(out / f"results.{fmt}").load()  # and our reader gives back what was written
    assert list(ours["Int64_output"]) == ints and list(ours["UInt64_output"]) == uints
    assert list(ours["String_output"]) == texts
    assert list(ours.time) == [0.0, 0.05, 0.1]


def test_record_names_an_unknown_variable_in_one_sentence(feedthrough, tmp_path, capsys):
    code = main(["run", str(feedthrough), "--record", "nope", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "no variable 'nope'" in err


def janus_sampler(workdir, native):
    spec = system.load(workdir / "pid.toml", workdir / "fmus")
    comps = system.instantiate(spec)
    record = list(dict.fromkeys(spec.desired + spec.measured + spec.signals))
    return master.Sampler(comps, spec.connections, spec.period, native=native), record


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
def test_a_long_run_goes_to_disk_through_a_bounded_buffer_and_keeps_every_row(workdir, monkeypatch, native):
    """With a buffer of 97 rows (a prime: its ends fall anywhere in the compiled cycle's runs)
    the file holds the same rows, bit for bit, as the run kept whole in memory."""
    from cosim.files.scenario import load
    scenario = load(workdir / "table2.toml")
    sampler, record = janus_sampler(workdir, native)
    whole = sampler.run(10.0, record, scenario)
    width = len(record) + 1
    monkeypatch.setattr(results, "CHUNK_BYTES", 97 * 8 * width)
    seen = []
    real_init = results.Recorder.__init__

    def spy(self, *args, **kw):
        real_init(self, *args, **kw)
        seen.append(self)
    monkeypatch.setattr(results.Recorder, "__init__", spy)
    sampler, record = janus_sampler(workdir, native)
    names = [f"{c}.{p}" for c, p in record]
    sink = results.ResultsFile(workdir / "results.csv", names)
    stored = sampler.run(10.0, record, scenario, sink=sink)
    sink.close()
    assert len(seen[0].buffer) == 97 and len(whole) == len(stored) == 1001
    back = open_results(workdir / "results.csv").load()
    assert back.names == names and np.array_equal(back.rows, whole.rows)


def test_a_plot_of_a_long_run_draws_every_stretch_s_smallest_and_largest_sample(tmp_path, monkeypatch):
    """decimated() against numpy over the raw samples: each of the bins keeps its minimum and
    maximum (what a pixel column of the plot shows), read from the file in blocks whose ends
    are not the bins' ends, the same as from memory."""
    rng = np.random.default_rng(7)
    n, bins = 100_003, 500
    t = np.arange(n) * 1e-3
    y = np.column_stack([np.sin(t) + 0.01 * rng.standard_normal(n), np.cumsum(rng.standard_normal(n))])
    y[12_345, 0] = 9.0  # a spike: a plot must not lose it
    res = Results(["a", "b"], np.column_stack([t, y]))
    td, yd = decimated(res, ["a", "b"], bins=bins)
    per = math.ceil(n / bins)
    assert len(td) <= bins * (2 + 2 * 2) and np.all(np.diff(td) >= 0) and td[0] == 0 and td[-1] == t[-1]
    for start in range(0, n, per):
        raw = y[start:start + per]
        inside = (td >= t[start]) & (td <= t[min(n, start + per) - 1])
        assert np.array_equal(yd[inside].max(axis=0), raw.max(axis=0))
        assert np.array_equal(yd[inside].min(axis=0), raw.min(axis=0))
    assert 9.0 in yd[:, 0]
    res.write_csv(tmp_path / "r.csv")
    monkeypatch.setattr(results.StoredResults, "BLOCK", 7_919)
    ts, ys = decimated(open_results(tmp_path / "r.csv"), ["a", "b"], bins=bins)
    assert np.array_equal(ts, td) and np.array_equal(ys, yd)
    short = Results(["a"], np.column_stack([t[:900], y[:900, 0]]))
    assert np.array_equal(decimated(short, ["a"], bins=bins)[1][:, 0], y[:900, 0])  # every sample


def test_compare_reads_a_parquet_run_as_it_reads_a_csv_one(workdir, capsys):
    outs = []
    for fmt in ("csv", "parquet"):
        out = workdir / fmt
        code = main(["run", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"),
                     "--stop-time", "5", "--format", fmt, "--out", str(out)])
        assert code == 0, capsys.readouterr().err
        outs.append(out)
    a = open_results(outs[0] / "results.csv").load()
    b = pq.read_table(outs[1] / "results.parquet")  # pyarrow's reader
    assert b.column_names == ["time"] + a.names
    assert np.array_equal(np.column_stack([b.column(n).to_numpy() for n in b.column_names]), a.rows)
    capsys.readouterr()
    assert main(["compare", str(outs[0]), str(outs[1]), "--out", str(workdir / "c.png")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[-1] for line in lines[1:3]] == ["-", "1.000"]  # joint 1 stands still to 5 s


def test_compare_of_a_run_with_no_tracking_error_says_no_ratio(workdir, capsys):
    """Joint 1 does not move in Table 2's first 5 s: its error is 0, B / A has no value (it was
    a ZeroDivisionError)."""
    out = workdir / "a"
    assert main(["run", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"),
                 "--stop-time", "2", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["compare", str(out), str(out), "--out", str(workdir / "c.png")]) == 0
    row = capsys.readouterr().out.splitlines()[1].split()
    assert row[0] == "1" and float(row[1]) == 0.0 and row[-1] == "-"


def test_64_bit_integers_from_an_input_file_reach_the_fmu_exactly(feedthrough, tmp_path, capsys):
    """--input: FMPy's CSV reader makes every cell a float (9007199254740993 became ...992,
    UINT64_MAX was refused as out of range); Feedthrough gives each input back as its output."""
    table = tmp_path / "in.csv"
    table.write_text(f'"time","Int64_input","UInt64_input"\n0,{INT64},{UINT64_MAX}\n1,{-INT64},{2 ** 63}\n')
    out = tmp_path / "o"
    code = main(["run", str(feedthrough), "--input", str(table), "--record", "Int64_output", "UInt64_output",
                 "--stop-time", "0.1", "--step", "0.05", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.reader(f))[1:]
    assert [(int(a), int(b)) for _, a, b in rows] == [(INT64, UINT64_MAX)] * 3  # held until t = 1
