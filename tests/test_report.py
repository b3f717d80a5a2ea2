"""report.html: self-contained, and it works in a real (headless) browser."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


@pytest.fixture(scope="module")
def report(office_run) -> Path:
    return office_run / "report.html"


def test_report_is_one_self_contained_file(report):
    text = report.read_text()
    assert "<script src" not in text and "<link" not in text and 'src="http' not in text  # opens offline
    assert text.count("<script") >= 2 and "plotly" in text.lower()
    assert 'id="frame"' in text and "Calibration per camera" in text and "pcp.average" in text
    assert text.count("data:image/jpeg;base64,") == 3 * 4  # three frames of the four cameras
    assert report.stat().st_mode & 0o044  # readable by others, like any other output


def test_report_renders_and_its_slider_moves_the_people(report, tmp_path):
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium (test extra) is not installed")
    if not Path(CHROMEDRIVER).is_file():
        pytest.skip("chromium and chromium-driver are not installed (apt install chromium chromium-driver)")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--enable-unsafe-swiftshader",
                "--window-size=1280,1300"):  # fmt: skip
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        driver.set_page_load_timeout(120)
        driver.get(report.as_uri())
        from selenium.webdriver.support.ui import WebDriverWait

        canvases = "return document.querySelectorAll('#view3d canvas').length"
        WebDriverWait(driver, 60).until(lambda d: d.execute_script(canvases) >= 1, "the 3D canvas never rendered")
        person = "return JSON.stringify(document.getElementById('view3d').data.map(t => t.x));"  # every trace
        before = driver.execute_script(person)
        driver.execute_script("const s = document.getElementById('frame'); s.value = 8; "
                              "s.dispatchEvent(new Event('input'));")  # fmt: skip
        assert driver.execute_script(person) != before, driver.get_log("browser")
        label = driver.execute_script("return document.getElementById('frame-label').textContent")
        assert label == "frame 8", (label, driver.get_log("browser"))
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
        driver.save_screenshot(str(tmp_path / "report.png"))  # kept with the test's files
        assert (tmp_path / "report.png").stat().st_size > 10_000
    finally:
        driver.quit()
