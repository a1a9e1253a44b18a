"""``highfi reproduce`` runs every seed scenario and writes figures, table and report.

On the small test mesh the numbers are not the production ones (docs/reproduction.md has
those); this checks the machinery: every figure, a finding per seed statement, the report."""

import json

from highfi.reproduce import reproduce, write_report


def test_reproduce_writes_everything(green_data_dir, monkeypatch, tmp_path):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(green_data_dir))
    out = tmp_path / "repro"
    data = reproduce(out)
    for name in ("fig08_09_histories_spectra_8m.png", "fig10_shapes.png", "fig11_length.png",
                 "fig12_height.png", "fig13_speed.png", "fig14_tyre_speed.png"):
        assert (out / name).stat().st_size > 5000, name
    assert len(data["findings"]) == 12
    assert json.loads((out / "findings.json").read_text())["soil"] == "ducarne2017"
    assert len(data["scenarios"]) == 14
    t_f, t_r = data["event_times_s"]
    assert 0 < t_f < t_r
    doc = tmp_path / "reproduction.md"
    write_report(data, out, doc, notes="NOTES HERE\n")
    text = doc.read_text()
    assert "repro/fig10_shapes.png" in text and "NOTES HERE" in text
    assert text.count("| yes |") + text.count("| **no** |") == 12


def test_axle_events_found_when_peak_order_differs():
    """Two groups of peaks 0.6 s apart whose largest peaks sit at different places in the
    group (entry for one axle, exit for the other): the lag is still 0.6 s."""
    import numpy as np

    from highfi.reproduce import _events

    t = np.arange(0.0, 4.0, 0.002)

    def burst(t0, a_entry, a_exit):
        return sum(a * np.exp(-(((t - t0 - d) / 0.03) ** 2)) * np.sin(2 * np.pi * 12 * (t - t0))
                   for a, d in ((a_entry, 0.0), (a_exit, 0.2)))

    v = burst(1.4, 1.0, 1.3) + burst(2.0, 1.4, 0.9)
    t_f, t_r = _events(t, v, 0.6)
    assert abs((t_r - t_f) - 0.6) < 0.01
    assert 1.3 < t_f < 1.7
