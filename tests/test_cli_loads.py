"""``highfi loads``: the CSV contract, the plot, and bad input (status 2, no traceback)."""

import subprocess
import sys

import numpy as np
import pytest

from highfi.cli import main
from highfi.road import Hump
from highfi.vehicle import VOLVO_FL6, simulate


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "highfi.cli", *args], capture_output=True,
                          text=True, timeout=120)


def test_loads_csv_matches_library_and_plot(tmp_path):
    out, png = tmp_path / "loads.csv", tmp_path / "loads.png"
    rc = main(["loads", "--shape", "flat-top", "--height-mm", "54", "--length-m", "1.7",
               "--speed-kmh", "30", "--out", str(out), "--plot", str(png)])
    assert rc == 0
    header = out.read_text().splitlines()[0]
    assert header == "t_s,x_front_m,x_rear_m,F_front_N,F_rear_N"
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    ref = simulate(VOLVO_FL6, Hump("flat-top", 0.054, 1.7), 30 / 3.6)
    np.testing.assert_allclose(table[:, 0], ref.t_s, atol=1e-6)
    np.testing.assert_allclose(table[:, 3:].T, ref.force_n, atol=1e-3)
    assert table[1, 0] - table[0, 0] == pytest.approx(0.005)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temp file


def test_point_contact_and_tyre_factor_flags(tmp_path):
    out = tmp_path / "p.csv"
    assert main(["loads", "--contact", "point", "--tyre-factor", "5", "--out", str(out)]) == 0
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    ref = simulate(VOLVO_FL6, Hump.default("flat-top"), 30 / 3.6, contact="point", tyre_factor=5)
    np.testing.assert_allclose(table[:, 3:].T, ref.force_n, atol=1e-3)
    # --integrator dop853: the default up to 0.3.0 (the default is foh)
    assert main(["loads", "--integrator", "dop853", "--out", str(out)]) == 0
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    dop = simulate(VOLVO_FL6, Hump.default("flat-top"), 30 / 3.6, integrator="dop853")
    foh = simulate(VOLVO_FL6, Hump.default("flat-top"), 30 / 3.6)
    np.testing.assert_allclose(table[:, 3:].T, dop.force_n, atol=1e-3)
    assert np.abs(dop.force_n - foh.force_n).max() > 1e-2  # the flag does something


@pytest.mark.parametrize(
    "args, words",
    [
        (["--height-mm", "0"], ["--height-mm", "0", "mm", "allowed range"]),
        (["--height-mm", "-20"], ["--height-mm", "-20"]),
        (["--height-mm", "nan"], ["--height-mm", "nan"]),
        (["--height-mm", "5000"], ["--height-mm", "5000", "500"]),
        (["--length-m", "0"], ["--length-m", "0", "m"]),
        (["--length-m", "-1"], ["--length-m", "-1"]),
        (["--speed-kmh", "0"], ["--speed-kmh", "0", "km/h"]),
        (["--speed-kmh", "-30"], ["--speed-kmh", "-30"]),
        (["--speed-kmh", "1000"], ["--speed-kmh", "1000", "144"]),
        (["--tyre-factor", "0"], ["--tyre-factor", "0"]),
        (["--tyre-factor", "-2"], ["--tyre-factor", "-2"]),
        (["--tyre-factor", "inf"], ["--tyre-factor", "inf"]),
        (["--shape", "sphere"], ["--shape", "sphere", "flat-top"]),
        (["--contact", "magic"], ["--contact", "magic", "radial"]),
        (["--shape", "half-sine", "--length-m", "0.25"], ["contact length", "0.25"]),
        (["--speed-kmh", "fast"], ["--speed-kmh", "fast"]),
        (["--shape", "watts", "--height-mm", "300", "--length-m", "0.5"],
         ["--height-mm = 300 mm", "Watts", "allowed range (0, 250) mm"]),
        (["--profile-csv", "x.csv", "--height-mm", "80"],
         ["--height-mm and --profile-csv", "give one or the other"]),
    ],
)
def test_bad_input_exits_2_without_traceback(args, words):
    res = run_cli("loads", *args)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    for w in words:
        assert w in res.stderr


def test_malformed_profile_file(tmp_path):
    f = tmp_path / "hump.csv"
    f.write_text("x_m,z_m\n0,0\n1,0.05\nbroken line\n")
    res = run_cli("loads", "--profile-csv", str(f))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "hump.csv" in res.stderr and "line 4" in res.stderr


def test_profile_files_that_are_not_utf8_csv_are_named(tmp_path):
    f = tmp_path / "excel.csv"
    f.write_bytes("x_m;z_m (Höhe)\n0;0\n".encode("cp1252"))
    res = run_cli("loads", "--profile-csv", str(f))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "excel.csv' is not UTF-8 text (byte 0xf6 at position 10)" in res.stderr
    res = run_cli("loads", "--profile-csv", str(tmp_path))
    assert res.returncode == 2 and "is a directory; give a CSV file" in res.stderr


def test_run_refuses_a_plot_into_a_missing_directory_before_computing(tmp_path):
    res = run_cli("run", "--plot", str(tmp_path / "no" / "p.png"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "--plot" in res.stderr and "does not exist" in res.stderr


def test_run_takes_a_soil_file_for_its_id(capsys):
    import json

    from highfi.pipeline import data_dir

    assert main(["run", "--soil", str(data_dir() / "soils" / "example_site.toml"),
                 "--json"]) == 0

    assert json.loads(capsys.readouterr().out)["scenario"]["soil"] == "example-site"


def test_tabulated_profile_runs(tmp_path):
    f = tmp_path / "hump.csv"
    x = np.linspace(-1.5, 1.5, 31)
    np.savetxt(f, np.column_stack([x, 0.06 * np.cos(np.pi * x / 3) ** 2]), delimiter=",",
               header="x_m,z_m", comments="")
    out = tmp_path / "o.csv"
    assert main(["loads", "--profile-csv", str(f), "--out", str(out)]) == 0
    assert np.loadtxt(out, delimiter=",", skiprows=1)[:, 3].max() > 39240 * 1.05


def test_sigterm_unwinds_like_ctrl_c_and_the_handler_is_restored(capsys):
    """run_command turns SIGTERM into an exception that unwinds the command (its finally
    blocks run: a long job keeps what it finished and stops its workers), exits 143 with
    a one-line message, and puts the previous SIGTERM handler back."""
    import argparse
    import os
    import signal
    import time

    from highfi.cli import run_command

    unwound = []

    def long_job(args):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(30)  # interrupted at once by the handler
            return 0
        finally:
            unwound.append(True)

    before = signal.getsignal(signal.SIGTERM)
    t0 = time.monotonic()
    rc = run_command("highfi", argparse.Namespace(func=long_job, command="run"))
    assert rc == 143 and unwound == [True] and time.monotonic() - t0 < 10
    assert capsys.readouterr().err.strip() == "highfi run: terminated (SIGTERM)"
    assert signal.getsignal(signal.SIGTERM) is before
