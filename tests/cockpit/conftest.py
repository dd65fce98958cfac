"""Fixtures of the cockpit tests: a real server on a free loopback port, and a real Chromium driven by Selenium."""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterator

import pytest

from drivelab.cockpit import protocol as p
from drivelab.cockpit.server import CockpitServer
from drivelab.cockpit.session import CockpitConfig, CockpitSession

PLAIN = p.ChooseWorld(track=4, scenario=None, scenery=False)
CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"


def wait_for(condition: Callable[[], object], timeout_s: float = 10.0, what: str = "the condition") -> object:
    """Poll ``condition`` until it returns something true; fail naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)


@pytest.fixture(name="wait_for")
def wait_for_fixture() -> Callable[..., object]:
    return wait_for


@pytest.fixture(name="javascript_errors")
def javascript_errors_fixture() -> Callable[..., list[str]]:
    return javascript_errors


@pytest.fixture
def server(tmp_path) -> Iterator[CockpitServer]:
    session = CockpitSession(CockpitConfig(world=PLAIN, record_dir=tmp_path / "rec"))
    with CockpitServer(session, port=0) as srv:
        yield srv


def _chromium_paths() -> tuple[str, str] | None:
    found = shutil.which("chromium") or (CHROMIUM if os.path.exists(CHROMIUM) else None)
    driver = shutil.which("chromedriver") or (CHROMEDRIVER if os.path.exists(CHROMEDRIVER) else None)
    return (found, driver) if found and driver else None


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium from the system's packages (``make test`` installs them where missing)."""
    paths = _chromium_paths()
    if paths is None:
        message = "Chromium and chromedriver are not installed (make test installs them: apt-get install chromium chromium-driver)"
        if os.environ.get("CI"):
            pytest.fail(message)  # CI must test in a real browser
        pytest.skip(message)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = paths[0]
    for arg in (
        "--headless=new",
        "--no-sandbox",  # tests run as root
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",  # the machine reaches no other host: nothing to look up
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1400,900",
    ):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(options=options, service=Service(paths[1]))
    driver.set_script_timeout(10)
    try:
        yield driver
    finally:
        driver.quit()


def javascript_errors(driver) -> list[str]:
    """Uncaught errors the page recorded, and the console's errors (failed loads included)."""
    errors = list(driver.execute_script("return window.cockpit ? window.cockpit.errors : ['the page did not load its script']"))
    return errors + [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]


@pytest.fixture
def page(browser, server):
    """The cockpit page open on a fresh server, streaming; any JavaScript error fails the test."""
    browser.get(server.url)
    wait_for(lambda: browser.execute_script("return window.cockpit && window.cockpit.frames > 3"), what="the first frames on the page")
    yield browser
    errors = javascript_errors(browser)
    browser.get("about:blank")  # the tab goes: the next test starts on its own server
    assert not errors, f"JavaScript errors on the page: {errors}"
