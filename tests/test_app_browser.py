"""The planning app in a real browser: ``streamlit run app.py`` on a free localhost port,
driven by Playwright on the system Chromium (Debian package ``chromium``).

Changes an input (the speed), checks that the numbers and the PPV chart change, and saves
screenshots (before and after) in the test's tmp dir. Skipped, with the reason, when
/usr/bin/chromium or the playwright package is missing."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from planner.demo import ensure_demo_data
from planner.serve import CHROMIUM, CHROMIUM_ARGS, running_app

if not Path(CHROMIUM).is_file():
    pytest.skip(f"{CHROMIUM} is missing (install the Debian package: apt-get install -y "
                "chromium)", allow_module_level=True)
import playwright.sync_api as sync_api  # noqa: E402 - in the test extras: missing, it fails


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    data = ensure_demo_data(tmp_path_factory.getbasetemp() / "planner-demo")
    # st.App's warm-up (planner.cache.warm_up) must have computed the default page
    with running_app(data, warmed_up=True) as url:
        yield url


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


# the first metric's text against v; a rerun replaces the element, so it is absent for a
# moment, and the wait goes on until it is back (a null there is not an answer)
_FIRST_METRIC = "document.querySelector('[data-testid=stMetricValue]')"
_FIRST_METRIC_IS_NOT = (f"v => {{ const e = {_FIRST_METRIC}; "
                        "return e !== null && e.innerText !== v; }")
_FIRST_METRIC_IS = (f"v => {{ const e = {_FIRST_METRIC}; "
                    "return e !== null && e.innerText === v; }")


def metric_values(page) -> list[str]:
    return page.locator('[data-testid="stMetricValue"]').all_inner_texts()


def chart_png(page) -> bytes:
    chart = page.locator('[data-testid="stVegaLiteChart"]').first
    chart.locator("canvas, svg").first.wait_for(state="visible")
    return chart.screenshot()


def wait_chart_changes(page, before: bytes, timeout_s: float = 20.0) -> bytes:
    t_end = time.monotonic() + timeout_s
    png = chart_png(page)
    while png == before and time.monotonic() < t_end:
        page.wait_for_timeout(250)
        png = chart_png(page)
    return png


def test_the_speed_sweep_is_drawn(server, browser, tmp_path):
    """'How fast?': its three "met up to" figures and its two charts (after the page's
    two), drawn: each chart's image holds the points' three colours' worth of shades (a
    blank or axes-only chart has a few grey ones)."""
    import io

    from PIL import Image
    page = browser.new_page(viewport={"width": 1500, "height": 2400})
    page.goto(server)
    page.get_by_text("How fast? The limits at 8 m versus speed").wait_for(timeout=90_000)
    # the section's figures follow its heading (streamlit sends the page as it is made)
    page.wait_for_function("() => [...document.querySelectorAll('[data-testid=stMetricLabel]')]"
                           ".filter(e => e.innerText.includes('met up to')).length >= 3",
                           timeout=90_000)
    labels = page.locator('[data-testid="stMetricLabel"]').all_inner_texts()
    assert sum("met up to" in t for t in labels) == 3, labels
    values = metric_values(page)
    assert all(re.search(r"km/h$", v) for v in values[-3:]), values
    charts = page.locator('[data-testid="stVegaLiteChart"]')
    assert charts.count() >= 4
    for i in (2, 3):
        charts.nth(i).locator("canvas, svg").first.wait_for(state="visible")
    page.wait_for_timeout(500)  # let vega draw
    for i in (2, 3):
        img = Image.open(io.BytesIO(charts.nth(i).screenshot())).convert("RGB")
        colours = {c for _, c in img.getcolors(maxcolors=1 << 20)}
        blue = sum(1 for r, g, b in colours if b > r + 40 and b > g + 10)  # the points
        assert blue >= 3, f"chart {i}: no blue points drawn ({len(colours)} colours)"
    page.screenshot(path=str(tmp_path / "app_speed.png"), full_page=True)
    assert page.locator('[data-testid="stException"]').count() == 0


def test_change_speed_updates_numbers_and_chart(server, browser, tmp_path):
    page = browser.new_page(viewport={"width": 1500, "height": 1400})
    t0 = time.perf_counter()
    page.goto(server)
    page.get_by_text("PPV at 8 m (max of x, y, z)").first.wait_for(timeout=90_000)
    page.locator('[data-testid="stMetricValue"]').first.wait_for()
    first_estimate_s = time.perf_counter() - t0
    page.get_by_text("Source: surrogate").first.wait_for()
    page.wait_for_timeout(500)  # let vega draw
    before_numbers = metric_values(page)
    before_chart = chart_png(page)
    page.screenshot(path=str(tmp_path / "app_before.png"), full_page=True)
    assert before_numbers[0].endswith("mm/s")

    speed = page.get_by_role("spinbutton", name="Speed (km/h)")
    speed.fill("55")
    speed.press("Enter")
    page.wait_for_function(
        _FIRST_METRIC_IS_NOT,
        arg=before_numbers[0], timeout=30_000)
    after_chart = wait_chart_changes(page, before_chart)
    after_numbers = metric_values(page)
    page.screenshot(path=str(tmp_path / "app_after.png"), full_page=True)
    print(f"first estimate {first_estimate_s:.2f} s; PPV at 8 m {before_numbers[0]} -> "
          f"{after_numbers[0]}; screenshots in {tmp_path}")
    assert after_numbers[0] != before_numbers[0] and after_numbers[0].endswith("mm/s")
    assert after_numbers[1] != before_numbers[1]
    assert after_chart != before_chart, "the PPV chart did not change"
    assert page.locator('[data-testid="stException"]').count() == 0
    assert (tmp_path / "app_after.png").stat().st_size > 10_000

    # bad input: a message naming parameter, value and allowed range; the app keeps going
    speed.fill("500")
    speed.press("Enter")
    page.get_by_text("speed_kmh = 500 km/h is out of range").first.wait_for(timeout=30_000)
    assert page.locator('[data-testid="stException"]').count() == 0
    speed.fill("30")
    speed.press("Enter")
    page.get_by_text("Source: surrogate").first.wait_for(timeout=30_000)
    # the rerun replaces the elements one by one: wait for the metric itself to come back
    page.wait_for_function(
        _FIRST_METRIC_IS,
        arg=before_numbers[0], timeout=30_000)
    assert metric_values(page)[0] == before_numbers[0]
    page.close()


def test_upload_a_list_of_scenarios(server, browser, tmp_path):
    """The "Many scenarios (CSV)" section in a real browser: upload the README's example
    file, press "Estimate all", and the summary table appears with one row per scenario
    and who answered it."""
    example = Path(__file__).resolve().parents[1] / "docs" / "examples" / "scenarios.csv"
    n = len(example.read_text().strip().splitlines()) - 1
    page = browser.new_page(viewport={"width": 1500, "height": 1400})
    page.goto(server)
    page.get_by_text("Many scenarios (CSV)").first.wait_for(timeout=90_000)
    page.locator('[data-testid="stFileUploader"] input[type="file"]').set_input_files(
        str(example))
    button = page.get_by_role("button", name=f"Estimate all {n} scenarios")
    button.wait_for(timeout=30_000)
    button.click()
    page.get_by_text(f"{n} scenarios:", exact=False).first.wait_for(timeout=60_000)
    caption = page.get_by_text(f"{n} scenarios:", exact=False).first.inner_text()
    page.get_by_text("Summary as CSV").first.wait_for(timeout=30_000)
    page.locator('[data-testid="stDataFrame"]').last.wait_for(state="visible")
    page.wait_for_timeout(500)
    page.screenshot(path=str(tmp_path / "app_batch.png"), full_page=True)
    print(f"{caption}; screenshot {tmp_path / 'app_batch.png'}")
    # the example's 90 km/h row is outside the surrogate's domain (10-70 km/h)
    assert "answered by the surrogate" in caption
    assert re.search(r"[1-9][0-9]* by the full solver", caption), caption
    assert page.locator('[data-testid="stException"]').count() == 0
    page.close()
