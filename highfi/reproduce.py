"""``highfi reproduce``: the seed paper's figures 8-14 and findings, with this model.

Every figure is regenerated from the full solver (Green's-function path) and every finding
of the seed's section 3.2 (DESIGN.md 6, item 6) is measured as a ratio and judged. The
markdown report puts the seed's statements beside the measured numbers.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from highfi.pipeline import run
from highfi.road import Hump
from highfi.scenario import Result, Scenario

SHAPES = ("flat-top", "half-sine", "watts")
D_REF = 8.0  # m, the seed's comparison distance
KMH = 1 / 3.6


def _at(res: Result, key: str, d: float = D_REF, comp: str = "max") -> float:
    i = int(np.argmin(np.abs(res.distances_m - d)))
    return float(getattr(res, key)[comp][i])


@dataclass(frozen=True)
class Finding:
    seed: str
    measured: str
    agrees: bool
    note: str = ""


def _scenarios(soil: str) -> dict[str, Scenario]:
    sc = {}
    for shape in SHAPES:
        h0 = Hump.default(shape)
        for v in (30, 60):
            sc[f"{shape} v{v}"] = Scenario(h0, v * KMH, soil=soil)
        sc[f"{shape} 2L"] = Scenario(Hump(shape, h0.height_m, 2 * h0.length_m), 30 * KMH,
                                     soil=soil)
        sc[f"{shape} 2h"] = Scenario(Hump(shape, 2 * h0.height_m, h0.length_m), 30 * KMH,
                                     soil=soil)
    for v in (30, 60):
        sc[f"flat-top v{v} kt5"] = Scenario(Hump.default("flat-top"), v * KMH, 5.0, soil=soil)
    return sc


def _events(t: np.ndarray, vz: np.ndarray, lag_s: float) -> tuple[float, float]:
    """Times (s) of the front and rear axle events of a velocity record.

    Each axle gives a group of peaks (hump entry, exit, ringing), and which peak of a group
    is the largest can change from one axle to the other, so single peaks are not compared.
    The lag is the largest local maximum of the autocorrelation of the energy envelope
    (v^2 summed over 0.1 s) between 0.5 and 1.5 expected lags (wheelbase / speed); the
    front event is where the envelope pair e(t) + e(t + lag) is largest."""
    dt = float(t[1] - t[0])
    e = np.convolve(vz**2, np.ones(max(1, int(round(0.1 / dt)))), mode="same")
    k = np.arange(max(1, int(0.5 * lag_s / dt)), min(len(e) - 1, int(1.5 * lag_s / dt)) + 1)
    corr = np.array([np.dot(e[:-j], e[j:]) for j in k])
    # the largest local maximum: the autocorrelation falls from its peak at zero lag
    # through the window's lower end, which is no event spacing
    peak = np.flatnonzero((corr[1:-1] > corr[:-2]) & (corr[1:-1] >= corr[2:])) + 1
    j = int(k[peak[np.argmax(corr[peak])]] if peak.size else k[np.argmax(corr)])
    i = int(np.argmax(e[:-j] + e[j:]))
    return float(t[i]), float(t[i + j])


def reproduce(out_dir: str | Path, soil: str = "ducarne2017",
              progress: Callable[[str], None] | None = None) -> dict:
    """Run the seed's scenarios, write the figures and ``findings.json``; return the data."""
    from highfi.plots import plot_histories, plot_indicators
    from highfi.vehicle import get_vehicle

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = _scenarios(soil)
    res: dict[str, Result] = {}
    for name, s in sc.items():
        if progress:
            progress(name)
        res[name] = run(s, histories_at_m=[D_REF] if name == "flat-top v30" else None)

    # Figs. 8-9: histories and spectra at 8 m, validation case
    val = res["flat-top v30"]
    h = val.histories
    plot_histories(out / "fig08_09_histories_spectra_8m.png", h.t_s, h.velocity_m_s[:, 0],
                   D_REF, title="Volvo FL6, 30 km/h, 54 mm flat-top: free-field velocity at 8 m")
    wb = get_vehicle("volvo-fl6").wheelbase_m
    t_f, t_r = _events(h.t_s, h.velocity_m_s[2, 0], wb / (30 * KMH))
    peak_8m = float(np.max(np.abs(h.velocity_m_s[:, 0])))

    # Fig. 10: three shapes versus distance
    plot_indicators(out / "fig10_shapes.png", [res[f"{s} v30"] for s in SHAPES], list(SHAPES),
                    title="Influence of profile shape (30 km/h)")
    # Figs. 11-13: bar charts at 8 m
    _bars(out / "fig11_length.png", res, "2L", ("L", "2L"), "Influence of length (8 m)")
    _bars(out / "fig12_height.png", res, "2h", ("h", "2h"), "Influence of height (8 m)")
    _bars(out / "fig13_speed.png", res, "v60", ("30 km/h", "60 km/h"),
          "Influence of speed (8 m)")
    # Fig. 14: tyre stiffness x1 / x5 at 30 / 60 km/h, flat-top, versus distance
    plot_indicators(out / "fig14_tyre_speed.png",
                    [res["flat-top v30"], res["flat-top v60"], res["flat-top v30 kt5"],
                     res["flat-top v60 kt5"]],
                    ["30 km/h", "60 km/h", "30 km/h, kt x5", "60 km/h, kt x5"],
                    title="Influence of speed and tyre stiffness (flat-top)")

    findings = _findings(res, t_r - t_f, peak_8m)
    ratios = {name: {"ppv_8m_mm_s": 1e3 * _at(r, "ppv_m_s"),
                     "kbf_max_8m_mm_s": 1e3 * _at(r, "kbf_max_m_s")} for name, r in res.items()}
    data = {"soil": soil, "event_times_s": [float(t_f), float(t_r)],
            "peak_velocity_8m_m_s": peak_8m, "scenarios": ratios,
            "validation_case": val.to_dict(),
            "findings": [f.__dict__ for f in findings]}
    (out / "findings.json").write_text(json.dumps(data, indent=2))
    (out / "findings.md").write_text(findings_table(findings))
    return data


def _bars(path: Path, res: dict, suffix: str, legend: tuple[str, str], title: str) -> None:
    from highfi.plots import _plt

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    x = np.arange(len(SHAPES))
    for ax, key, label in zip(axes, ("ppv_m_s", "kbf_max_m_s"), ("PPV", "KB_F,max"),
                              strict=True):
        base = [1e3 * _at(res[f"{s} v30"], key) for s in SHAPES]
        alt = [1e3 * _at(res[f"{s} {suffix}"], key) for s in SHAPES]
        ax.bar(x - 0.2, base, 0.4, label=legend[0])
        ax.bar(x + 0.2, alt, 0.4, label=legend[1])
        ax.set_xticks(x, SHAPES)
        ax.set_ylabel(f"{label} at 8 m [mm/s]")
        ax.legend()
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _ratio(res: dict, a: str, b: str, key: str) -> float:
    return _at(res[a], key) / _at(res[b], key)


def _findings(res: dict, lag_s: float, peak_8m: float) -> list[Finding]:
    out = []
    for key, label in (("ppv_m_s", "PPV"), ("kbf_max_m_s", "KB_F,max")):
        ft, hs, wt = (_at(res[f"{s} v30"], key) for s in SHAPES)
        out.append(Finding(
            f"{label}: flat-top gives more than half-sine, which gives slightly more than Watts",
            f"at 8 m: flat-top/half-sine = {ft / hs:.2f}, half-sine/Watts = {hs / wt:.2f}",
            ft > hs > wt and hs / wt < 1.5))
    # (scenario suffix, seed statement, ratio label, agreement test on the 3 shape ratios)
    studies = (
        ("2L", "doubling L roughly halves it at 8 m", "2L/L",
         lambda r: all(0.3 <= x <= 0.7 for x in r)),
        ("2h", "doubling h raises it, least for half-sine", "2h/h",
         lambda r: all(x > 1 for x in r) and r[1] == min(r)),
        ("v60", "30 -> 60 km/h raises it, most for Watts", "60/30 km/h",
         lambda r: all(x > 1 for x in r) and r[2] == max(r)),
    )
    for suffix, statement, ratio_label, agrees in studies:
        for key, label in (("ppv_m_s", "PPV"), ("kbf_max_m_s", "KB_F,max")):
            r = [_ratio(res, f"{s} {suffix}", f"{s} v30", key) for s in SHAPES]
            shown = ", ".join(f"{s} {x:.2f}" for s, x in zip(SHAPES, r, strict=True))
            out.append(Finding(f"{label}: {statement}", f"{ratio_label} at 8 m: {shown}",
                               agrees(r)))
    for key, label in (("ppv_m_s", "PPV"), ("kbf_max_m_s", "KB_F,max")):
        k30 = _ratio(res, "flat-top v30 kt5", "flat-top v30", key)
        s1 = _ratio(res, "flat-top v60", "flat-top v30", key)
        s5 = _ratio(res, "flat-top v60 kt5", "flat-top v30 kt5", key)
        out.append(Finding(f"{label}: tyre stiffness x5 raises it and the speed effect",
                           f"kt x5 / x1 at 30 km/h: {k30:.2f}; speed effect 60/30: x1 {s1:.2f},"
                           f" x5 {s5:.2f}", k30 > 1 and s5 > s1))
    out.append(Finding("front and rear axle events about 0.6 s apart at 30 km/h",
                       f"{lag_s:.2f} s between the front and rear axle events at 8 m"
                       " (envelope correlation)",
                       abs(lag_s - 0.6) < 0.06))
    out.append(Finding("free-field velocity at 8 m of the order of 1e-4 m/s (Figs. 8-9)",
                       f"peak {peak_8m:.2e} m/s", 2e-5 <= peak_8m <= 5e-4))
    return out


def findings_table(findings: list[Finding]) -> str:
    rows = ["| seed finding (section 3.2) | this model | agrees |", "|---|---|---|"]
    for f in findings:
        rows.append(f"| {f.seed} | {f.measured} | {'yes' if f.agrees else '**no**'} |")
    return "\n".join(rows) + "\n"


REPORT = """# Reproduction of Ducarne, Ainalis & Kouroussis (2017)

Generated by `highfi reproduce --out {out_arg}` (highfi {version}, soil `{soil}`, Green's
function of the production mesh: {n_dofs} DOF, h = {h_m:g} m, f_max = {f_max:g} Hz,
dt = {dt:g} s). Every number below is measured by that command; the seed's statements are
quoted beside them. The seed's figures are not reproduced here (copyright): its section and
figure numbers are given so the reader can put them side by side.

## Figs. 8-9: the validation case (Volvo FL6, 30 km/h, 54 mm flat-top), 8 m from the road

![histories and spectra at 8 m]({out_rel}/fig08_09_histories_spectra_8m.png)

Seed: "The passage of the front wheels is identified as the first significant vibration
event while the vibration induced by the rear wheels occurs approximately 0.6 s later";
measured velocities of the order of 1e-4 m/s (Figs. 8-9).
This model: events at {t_front:.2f} s and {t_rear:.2f} s ({lag:.2f} s apart); peak
velocity {peak:.2e} m/s.

## Fig. 10: profile shape (30 km/h)

![shapes]({out_rel}/fig10_shapes.png)

Seed (3.2.1): "The trapezoidal obstacle, despite the smaller dimensions, induces stronger
ground vibrations than the other two obstacles [...] The Watts and half-sine obstacles
present similar levels of vibration, with a slightly smaller magnitude for the Watts
obstacle."

## Fig. 11: length L against 2L (8 m)

![length]({out_rel}/fig11_length.png)

Seed (3.2.2): "for an obstacle twice as long [...] the PPV and KBF of the vibrations 8 m
away from the road are approximately halved."

## Fig. 12: height h against 2h (8 m)

![height]({out_rel}/fig12_height.png)

Seed (3.2.3): "the difference in magnitude of the ground vibrations is less noticeable for
the half-sine profile than for the circular and trapezoidal obstacles."

## Fig. 13: 30 against 60 km/h (8 m)

![speed]({out_rel}/fig13_speed.png)

Seed (3.2.4): "the influence of speed has a greater effect for the Watts profile."

## Fig. 14: tyre stiffness x1 and x5 at 30 and 60 km/h (flat-top)

![tyre]({out_rel}/fig14_tyre_speed.png)

Seed (3.2.4): "a 5-times greater tyre stiffness results in higher level ground vibrations
[...] increasing the stiffness of the tyres also increases the influence of the speed".

## The findings as measured ratios ("max" over components, 8 m)

{table}
{notes}
Indicator values of every scenario: `{out_arg}/findings.json`.
"""


def write_report(data: dict, out_dir: str | Path, doc_path: str | Path, notes: str = "") -> None:
    from highfi import __version__
    from highfi.pipeline import get_green

    gf = get_green(data["soil"])
    out_rel = Path(out_dir)
    doc_path = Path(doc_path)
    try:
        out_rel = Path(out_dir).resolve().relative_to(doc_path.resolve().parent)
    except ValueError:
        pass
    t_f, t_r = data["event_times_s"]
    findings = [Finding(**f) for f in data["findings"]]
    text = REPORT.format(out_rel=out_rel.as_posix(), out_arg=Path(out_dir).as_posix(),
                         version=__version__, soil=data["soil"],
                         n_dofs=gf.meta["n_dofs"], h_m=gf.h_m, f_max=gf.f_max_hz, dt=gf.dt_s,
                         t_front=t_f, t_rear=t_r, lag=t_r - t_f,
                         peak=data["peak_velocity_8m_m_s"], table=findings_table(findings),
                         notes=notes)
    doc_path.parent.mkdir(parents=True, exist_ok=True)
    doc_path.write_text(text)
