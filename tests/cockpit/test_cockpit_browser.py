"""The cockpit in a real browser: keys drive the car, the record key writes a log, a pilot drives and is taken over."""

from __future__ import annotations

import time

from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.support.select import Select

from drivelab.data.reader import read_logs


def telemetry(page) -> dict:
    return page.execute_script("return window.cockpit.telemetry")


def hold(page, key: str, seconds: float) -> None:
    ActionChains(page).key_down(key).pause(seconds).key_up(key).perform()


def test_pressing_keys_moves_the_car(page, server, wait_for):
    assert telemetry(page)["speed_mph"] == 0.0
    hold(page, Keys.ARROW_UP, 1.5)
    t = telemetry(page)
    assert t["speed_mph"] > 5 and t["progress_m"] > 2
    ActionChains(page).key_down(Keys.ARROW_LEFT).perform()
    wait_for(lambda: telemetry(page)["steering"] < -0.2, what="steering to the left")
    ActionChains(page).key_up(Keys.ARROW_LEFT).perform()
    wait_for(lambda: abs(telemetry(page)["steering"]) < 1e-6, what="the steering back at center")
    assert float(page.find_element(By.ID, "t-speed").text) > 5  # shown on the page
    latencies = page.execute_script("return window.cockpit.latencies_ms")
    assert len(latencies) == 2 and all(0 < x < 2000 for x in latencies)  # each key press timed to its frame


def test_a_recording_made_from_the_page_reads_back(page, server, tmp_path, wait_for):
    ActionChains(page).send_keys("r").perform()
    wait_for(lambda: telemetry(page)["recording"], what="the recording to start")
    hold(page, Keys.ARROW_UP, 1.2)
    wait_for(lambda: telemetry(page)["recorded_frames"] >= 30, what="30 recorded frames")
    page.find_element(By.ID, "btn-record").click()
    wait_for(lambda: not telemetry(page)["recording"], what="the recording to stop")
    log = read_logs([tmp_path / "rec"], strict=True)  # every row with its three images
    assert len(log) >= 30 and log.ground_truth is not None
    assert log.throttle.max() > 0.9 and log.speed_mph.max() > 3


def test_autonomous_mode_drives_and_a_take_over_is_counted(page, server, wait_for):
    page.find_element(By.ID, "btn-autonomous").click()
    wait_for(lambda: telemetry(page)["mode"] == "autonomous", what="autonomous mode")
    wait_for(lambda: telemetry(page)["progress_m"] > 4, what="the pilot to drive 4 m")  # nobody pressed a key
    assert telemetry(page)["autonomy_pct"] == 100.0
    ActionChains(page).send_keys("t").perform()
    wait_for(lambda: telemetry(page)["mode"] == "taken_over", what="the take-over")
    assert telemetry(page)["takeovers"] == 1
    ActionChains(page).send_keys("t").perform()
    wait_for(lambda: telemetry(page)["mode"] == "autonomous", what="the hand back")
    assert telemetry(page)["autonomy_pct"] < 100.0
    assert "1 take-over" in page.find_element(By.ID, "t-interventions").text


def test_a_javascript_error_on_the_page_is_caught(page, javascript_errors):
    page.execute_script("setTimeout(() => { throw new Error('boom from the test'); }, 0)")
    time.sleep(0.2)
    errors = javascript_errors(page)
    assert any("boom from the test" in e for e in errors)
    page.execute_script("window.cockpit.errors.length = 0")
    page.get_log("browser")  # read: the fixture's own check sees only what comes after


def test_the_center_camera_alone_streams_one_camera(page, server, wait_for):
    page.find_element(By.ID, "three").click()  # three cameras -> the center one
    wait_for(lambda: server.session.views.names == ("center",), what="the views to shrink to the center camera")
    assert not page.find_element(By.ID, "view-left").is_displayed()


def test_the_mouse_and_a_gamepad_steer(page, server, wait_for):
    cameras = page.find_element(By.ID, "cameras")
    width = cameras.size["width"]
    ActionChains(page).move_to_element_with_offset(cameras, -width // 4, 0).click_and_hold().perform()  # left of center
    wait_for(lambda: telemetry(page)["steering"] < -0.2, what="the mouse to steer left")
    ActionChains(page).release().perform()
    wait_for(lambda: abs(telemetry(page)["steering"]) < 0.05, what="the steering back after the mouse let go")
    # the browser's Gamepad API, with a pad whose stick is pushed right and whose right trigger is pressed
    page.execute_script(
        "const buttons = Array.from({length: 8}, (_, i) => ({value: i === 7 ? 1 : 0, pressed: i === 7}));"
        "navigator.getGamepads = () => [{id: 'test pad', axes: [0.6, 0], buttons}];"
    )
    wait_for(lambda: telemetry(page)["steering"] > 0.3 and telemetry(page)["throttle"] > 0.5, what="the gamepad to steer and accelerate")


def test_the_world_form_loads_another_track_and_scenario(page, server, wait_for):
    track = page.find_element(By.ID, "w-track")
    track.clear()
    track.send_keys("12")
    Select(page.find_element(By.ID, "w-scenario")).select_by_value("stopped_car")
    page.find_element(By.ID, "btn-load").click()
    wait_for(lambda: telemetry(page)["track"] == 12 and telemetry(page)["scenario"] == "stopped_car", what="track 12 with a stopped car")
    assert server.session.sim.track_seed == 12 and server.session.sim.scenario.obstacles
