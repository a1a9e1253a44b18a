"""Benchmark: the planning app's responsiveness, and the README screenshot.

Run: python benchmarks/bench_app.py [--data DIR | --demo] [--repeat N] [--screenshot PNG]

Prints medians of
1. page load to first estimate in a real browser (Playwright, system Chromium):
   the first session after the server starts ("cold": imports torch, loads the model),
   new sessions on a running server (a fresh browser context: empty cache), and reloads
   (browser cache warm);
2. after a widget change (the speed, a new value each time, so never from the cache):
   the server-side time of the script run (measured by the app itself and shown at the
   bottom of the page), and the browser round trip until the new number is on the page;
3. the same server-side time through streamlit's AppTest (no browser), after a change of
   the hump's height (the "How fast?" speed sweep computed again too), and after a change
   to a scenario the model's accuracy gate sends to the full solver
   (``surrogate gate``): what a planner waits for in about a quarter of the scenarios.
Targets (issue 6): first estimate <= 5 s; new estimate after a widget change <= 300 ms
server-side.

Data: ``--data DIR`` (a data directory), else the repository's ``data/`` if it holds a
registered surrogate of ducarne2017 and its Green's functions, else (or with ``--demo``)
planner.demo's small data directory (toy surrogate, small Green's function) in a temp dir.
``--screenshot docs/app_screenshot.png`` saves a full-page screenshot with the three hump
shapes in the comparison.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from planner.demo import ensure_demo_data  # noqa: E402
from planner.serve import CHROMIUM, CHROMIUM_ARGS, running_app  # noqa: E402

METRIC = '[data-testid="stMetricValue"]'
RUN_CAPTION = re.compile(r"server time for this page: (\d+) ms \(run (\d+)\)")


def pick_data(args) -> tuple[Path, str]:
    if args.data:
        return Path(args.data), "given"
    real = REPO / "data"
    if not args.demo and (real / "models" / "ducarne2017" / "meta.json").is_file() and \
            (real / "green" / "ducarne2017" / "green.npz").is_file():
        return real, "repository data/ (registered surrogate)"
    d = Path(tempfile.gettempdir()) / "humpvib-planner-demo"
    return ensure_demo_data(d), "planner.demo toy data (NOT the production model)"


def page_caption(page) -> tuple[int, int] | None:
    for text in page.locator('[data-testid="stCaptionContainer"]').all_inner_texts():
        m = RUN_CAPTION.search(text)
        if m:
            return int(m.group(1)), int(m.group(2))
    return None


def wait_run(page, after_run: int, timeout_s: float = 30.0) -> tuple[int, int]:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        c = page_caption(page)
        if c and c[1] > after_run:
            return c
        page.wait_for_timeout(20)
    raise TimeoutError("the app did not finish a new run")


def load_page(browser, url: str, viewport=(1500, 1400)):
    ctx = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]})
    page = ctx.new_page()
    t0 = time.perf_counter()
    page.goto(url)
    page.get_by_text("PPV at 8 m (max of x, y, z)").first.wait_for(timeout=120_000)
    page.locator(METRIC).first.wait_for()
    return ctx, page, time.perf_counter() - t0


def set_number(page, label: str, value: float) -> None:
    box = page.get_by_role("spinbutton", name=label)
    box.fill(f"{value:g}")
    box.press("Enter")


def choose(page, label: str, option: str) -> None:
    page.get_by_test_id("stSelectbox").filter(has_text=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def cold_starts(data: Path, starts: int) -> dict:
    """Page load to first estimate in the first session of a fresh server: at once after
    it answers, and after its warm-up of the default page (planner.cache.warm_up) has
    finished; alternated, ``starts`` of each."""
    from playwright.sync_api import sync_playwright

    out: dict = {"at_once": [], "after_warm_up": [], "warm_up_s": []}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                                     args=CHROMIUM_ARGS)
        for _ in range(starts):
            for warmed in (False, True):
                t0 = time.perf_counter()
                with running_app(data, warmed_up=warmed) as url:
                    if warmed:
                        out["warm_up_s"].append(time.perf_counter() - t0)
                    ctx, _, t = load_page(browser, url)
                    ctx.close()
                out["after_warm_up" if warmed else "at_once"].append(t)
        browser.close()
    return out


def browser_bench(url: str, repeat: int, screenshot: Path | None) -> dict:
    from playwright.sync_api import sync_playwright

    out: dict = {}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                                     args=CHROMIUM_ARGS)
        ctx, page, cold = load_page(browser, url)
        out["cold_first_estimate_s"] = cold
        ctx.close()
        warm = []
        for _ in range(repeat):
            ctx, page, t = load_page(browser, url)
            warm.append(t)
            ctx.close()
        out["warm_first_estimate_s"] = warm
        ctx, page, _ = load_page(browser, url)
        reload = []
        for _ in range(repeat):  # a returning user: the browser has the page's scripts
            t0 = time.perf_counter()
            page.reload()
            page.get_by_text("PPV at 8 m (max of x, y, z)").first.wait_for(timeout=120_000)
            page.locator(METRIC).first.wait_for()
            reload.append(time.perf_counter() - t0)
        out["reload_first_estimate_s"] = reload
        server_ms, roundtrip_ms = [], []
        run = wait_run(page, 0)[1]
        for i in range(repeat):
            before = page.locator(METRIC).first.inner_text()
            t0 = time.perf_counter()
            set_number(page, "Speed (km/h)", 31.0 + 3.7 * i)  # a new scenario every time
            page.wait_for_function(
                "v => document.querySelector('[data-testid=\"stMetricValue\"]').innerText "
                "!== v", arg=before, timeout=30_000)
            roundtrip_ms.append(1e3 * (time.perf_counter() - t0))
            ms, run = wait_run(page, run)
            server_ms.append(ms)
        out["change_server_ms"] = server_ms
        out["change_roundtrip_ms"] = roundtrip_ms
        if screenshot is not None:
            set_number(page, "Speed (km/h)", 30.0)
            run = wait_run(page, run)[1]
            for shape in ("flat-top", "half-sine", "watts"):
                if shape != "flat-top":
                    choose(page, "Hump shape", shape)
                    run = wait_run(page, run)[1]
                page.get_by_role("button", name="Add to comparison").click()
                run = wait_run(page, run)[1]
            choose(page, "Hump shape", "flat-top")
            wait_run(page, run)
            # streamlit scrolls inside its main block: a viewport as tall as the page (its
            # sections down to "Many scenarios") shows the whole of it
            page.set_viewport_size({"width": 1500, "height": 2900})
            page.wait_for_timeout(2000)  # let vega draw every chart
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(screenshot), full_page=True)
            out["screenshot"] = str(screenshot)
        ctx.close()
        browser.close()
    return out


def apptest_bench(data: Path, repeat: int) -> dict:
    from streamlit.testing.v1 import AppTest

    os.environ["HUMPVIB_DATA_DIR"] = str(data)
    at = AppTest.from_file(str(REPO / "app.py"), default_timeout=120)
    t0 = time.perf_counter()
    at.run()
    first = time.perf_counter() - t0
    script_ms, wall_ms = [], []
    for i in range(repeat):
        at.number_input(key="speed_kmh").set_value(32.0 + 3.3 * i)
        t0 = time.perf_counter()
        at.run()
        wall_ms.append(1e3 * (time.perf_counter() - t0))
        script_ms.append(at.session_state["last_run_ms"])
        assert at.session_state["current_doc"]["source"] == "surrogate", "not a surrogate run"
    # a new hump height: the page's estimate and the speed sweep ("How fast?", 61 speeds in
    # one batch) both computed again (a speed change reuses the sweep)
    hump_ms = []
    for i in range(repeat):
        # lower than the seed's 54 mm: its ramps stay below the 0.3 slope above which a
        # model of a 0.4.0 set defers to the full solver (docs/tyre.md)
        at.number_input(key="height_mm").set_value(50.0 - 2.5 * i)
        at.run()
        hump_ms.append(at.session_state["last_run_ms"])
        assert at.session_state["current_doc"]["source"] == "surrogate", "not a surrogate run"
    out = {"apptest_first_run_s": first, "apptest_change_script_ms": script_ms,
           "apptest_change_wall_ms": wall_ms, "apptest_hump_change_script_ms": hump_ms}
    # scenarios the accuracy gate sends to the full solver (slow crossings of long
    # half-sine humps, where the surrogate's interval is widest); a model without a gate
    # answers them itself, and they are then not counted
    gated = []
    for i in range(repeat):
        for k, v in (("shape", "half-sine"), ("height_mm", 100.0), ("tyre_factor", 2.0),
                     ("length_m", 5.0 + 0.05 * i), ("speed_kmh", 12.0 + 0.3 * i)):
            at.session_state[k] = v
        at.run()
        if at.session_state["current_doc"]["source"] != "surrogate":
            gated.append(at.session_state["last_run_ms"])
    out["apptest_gated_change_script_ms"] = gated
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", help="data directory (default: data/ if it has a model, else demo)")
    p.add_argument("--demo", action="store_true", help="use planner.demo's toy data")
    p.add_argument("--repeat", type=int, default=7)
    p.add_argument("--screenshot", type=Path, help="save a full-page screenshot here")
    p.add_argument("--starts", type=int, default=3,
                   help="fresh server starts for the first-session figures (each twice)")
    p.add_argument("--no-browser", action="store_true", help="AppTest timings only")
    args = p.parse_args(argv)
    data, what = pick_data(args)
    print(f"data: {data} ({what})")
    res = {}
    if not args.no_browser:
        if not Path(CHROMIUM).is_file():
            sys.exit(f"{CHROMIUM} is missing (apt-get install -y chromium); use --no-browser")
        with running_app(data) as url:
            res |= browser_bench(url, args.repeat, args.screenshot)
        if args.starts > 0:
            res["cold"] = cold_starts(data, args.starts)
    res |= apptest_bench(data, args.repeat)
    med = statistics.median
    if "cold" in res:
        c = res["cold"]
        print(f"first session of a fresh server, page load -> first estimate (median of "
              f"{args.starts} starts): at once after it answers {med(c['at_once']):.2f} s, "
              f"after its warm-up {med(c['after_warm_up']):.2f} s   (target <= 5 s)")
        print(f"  at once: {[round(x, 2) for x in c['at_once']]}; after the warm-up: "
              f"{[round(x, 2) for x in c['after_warm_up']]}; server start to warmed up: "
              f"{[round(x, 1) for x in c['warm_up_s']]} s")
    if "cold_first_estimate_s" in res:
        print(f"page load -> first estimate, first session after server start: "
              f"{res['cold_first_estimate_s']:.2f} s")
        print(f"page load -> first estimate, new session (median of {args.repeat}): "
              f"{med(res['warm_first_estimate_s']):.2f} s   (target <= 5 s)")
        print(f"page reload -> first estimate (browser cache warm, median): "
              f"{med(res['reload_first_estimate_s']):.2f} s")
        print(f"widget change -> new estimate, server-side script time (median): "
              f"{med(res['change_server_ms']):.0f} ms   (target <= 300 ms)  "
              f"all: {res['change_server_ms']}")
        print(f"widget change -> new number in the browser, round trip (median): "
              f"{med(res['change_roundtrip_ms']):.0f} ms")
    print(f"AppTest: first run {res['apptest_first_run_s']:.2f} s; widget change, script "
          f"time (median) {med(res['apptest_change_script_ms']):.0f} ms, at.run() wall "
          f"(median) {med(res['apptest_change_wall_ms']):.0f} ms")
    print(f"AppTest: a new hump height (the speed sweep computed again), script time "
          f"(median) {med(res['apptest_hump_change_script_ms']):.0f} ms")
    gated = res["apptest_gated_change_script_ms"]
    if gated:
        print(f"AppTest: widget change to a scenario the accuracy gate sends to the full "
              f"solver ({len(gated)} of {args.repeat}), script time (median) "
              f"{med(gated):.0f} ms, all: {[round(x) for x in gated]}")
    if "screenshot" in res:
        print(f"screenshot: {res['screenshot']}")


if __name__ == "__main__":
    main()
