"""The cockpit as a person uses it: a real Chromium tab on ``drivelab cockpit``, recording with three cameras.

Starts ``drivelab cockpit`` as its own process (so that its CPU is its own), opens the page in
headless Chromium (Debian's chromium and chromedriver, driven by Selenium), starts recording from
the page, then measures:

- the stream: frames drawn by the page per second with the three 320x160 cameras and the top-down
  view, while recording (target >= 30 frames/s: every simulator step);
- key press to frame: from the page's keydown event to the first frame drawn whose telemetry
  acknowledges that key's input, over ``--presses`` presses (target median <= 50 ms);
- CPU per viewer: the server's CPU time per wall second with 0, 1, 2 and 4 more viewers (websocket
  clients that receive every frame as a tab does), and the slope;
- the codecs a page decodes natively, on the same three camera frames and top-down view: encode time
  and bytes per step for JPEG at three qualities, WebP and PNG (what "as JPEG or whatever measures
  best" was chosen on).

    python benchmarks/cockpit.py [--seconds 10] [--presses 40] [--json out.json] [--screenshot docs/images/cockpit.png]

``--screenshot`` ends with the README's picture: ``expert-avoid`` in autonomous mode passing a stopped car on
held-out track 10021, chosen through the page's own form and buttons, captured while the warning is on.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np


def _stat(pid: int) -> list[str]:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process, from /proc (Linux)."""
    fields = _stat(pid)
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def tree_cpu_s(root: int) -> float:
    """CPU time of a process and all its descendants alive now (the browser's many processes)."""
    parent = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                parent[int(name)] = int(_stat(int(name))[1])
            except (OSError, IndexError):
                continue
    tree, grew = {root}, True
    while grew:
        grew = False
        for pid, ppid in parent.items():
            if ppid in tree and pid not in tree:
                tree.add(pid)
                grew = True
    total = 0.0
    for pid in tree:
        try:
            total += cpu_s(pid)
        except OSError:
            continue
    return total


def start_server(record_dir: str) -> tuple[subprocess.Popen, int]:
    cmd = [sys.executable, "-m", "drivelab", "cockpit", "--port", "0", "--track", "3", "--record", record_dir]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = proc.stdout.readline()
    if "http://127.0.0.1:" not in line:
        proc.kill()
        raise SystemExit(f"drivelab cockpit did not start: {line!r}")
    return proc, int(line.split("http://127.0.0.1:")[1].split("/")[0])


def open_browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic", "--no-first-run"):
        options.add_argument(arg)
    for arg in ("--disable-background-networking", "--disable-component-update", "--disable-sync", "--window-size=1400,900"):
        options.add_argument(arg)
    return webdriver.Chrome(options=options, service=Service("/usr/bin/chromedriver"))


class Watcher(threading.Thread):
    """A viewer that receives every frame, as a watching tab does (it decodes nothing: the server's cost is measured)."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port, self.frames = port, 0
        self.stop, self.connected = threading.Event(), threading.Event()

    def run(self) -> None:
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{self.port}/ws", max_queue=None) as ws:
            ws.send(json.dumps({"type": "view", "cameras": ["left", "center", "right", "topdown"]}))
            self.connected.set()
            while not self.stop.is_set():
                try:
                    if isinstance(ws.recv(timeout=0.5), bytes):
                        self.frames += 1
                        ws.send('{"type": "drawn"}')
                except TimeoutError:
                    continue


def codecs(repeats: int = 30) -> dict[str, dict[str, float]]:
    """Encode cost and size of one step's views (three 320x160 cameras and the 240x240 top-down view)."""
    import cv2

    from drivelab.sim.simulator import Simulator

    sim = Simulator(3)
    sim.reset(s_m=120.0)
    views = [*sim.render(["left", "center", "right"]).values(), sim.render_topdown(240, 50.0)]
    bgr = [cv2.cvtColor(v, cv2.COLOR_RGB2BGR) for v in views]
    out = {}
    for name, ext, params in (
        ("jpeg q70", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 70]),
        ("jpeg q80", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 80]),
        ("jpeg q90", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 90]),
        ("webp q80", ".webp", [cv2.IMWRITE_WEBP_QUALITY, 80]),
        ("png", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 1]),
    ):
        t0 = time.perf_counter()
        for _ in range(repeats):
            size = sum(len(cv2.imencode(ext, img, params)[1]) for img in bgr)
        out[name] = {"encode_ms_per_step": round((time.perf_counter() - t0) / repeats * 1e3, 2), "kib_per_step": round(size / 1024, 1)}
    return out


def screenshot(browser, path: str) -> None:
    """The page as a person sets it up: a held-out track with a stopped car, expert-avoid driving, the warning on."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.select import Select

    if browser.execute_script("return window.cockpit.telemetry.recording"):
        ActionChains(browser).send_keys("r").perform()
    track = browser.find_element(By.ID, "w-track")
    track.clear()
    track.send_keys("10021")
    Select(browser.find_element(By.ID, "w-scenario")).select_by_value("stopped_car")
    seed = browser.find_element(By.ID, "w-seed")
    seed.clear()
    seed.send_keys("10000")
    browser.find_element(By.ID, "btn-load").click()
    while browser.execute_script("return window.cockpit.telemetry.track") != 10021:
        time.sleep(0.1)
    Select(browser.find_element(By.ID, "pilot")).select_by_value("expert-avoid")
    browser.find_element(By.ID, "btn-autonomous").click()
    deadline = time.monotonic() + 120
    while browser.execute_script("return window.cockpit.telemetry.warning") == "clear" and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.6)  # into the pass
    browser.save_screenshot(path)
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each measuring window")
    ap.add_argument("--presses", type=int, default=40)
    ap.add_argument("--json", default=None)
    ap.add_argument("--screenshot", default=None, metavar="PNG", help="end with a screenshot of a warned pass")
    args = ap.parse_args()
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    out: dict[str, object] = {"machine": f"{platform.machine()}, {os.cpu_count()} cores", "python": platform.python_version()}
    out["codecs"] = codecs()
    with tempfile.TemporaryDirectory() as tmp:
        proc, port = start_server(os.path.join(tmp, "rec"))
        browser = open_browser()
        try:
            browser.get(f"http://127.0.0.1:{port}/")
            while not browser.execute_script("return window.cockpit.frames > 10"):
                time.sleep(0.1)
            js = "return window.cockpit"
            ActionChains(browser).send_keys("r").perform()  # record, as a person would
            ActionChains(browser).key_down(Keys.ARROW_UP).perform()
            time.sleep(2.0)
            browser_pid = browser.service.process.pid
            f0, c0, b0, t0 = browser.execute_script(js + ".frames"), cpu_s(proc.pid), tree_cpu_s(browser_pid), time.monotonic()
            time.sleep(args.seconds)
            f1, c1, b1, t1 = browser.execute_script(js + ".frames"), cpu_s(proc.pid), tree_cpu_s(browser_pid), time.monotonic()
            tel = browser.execute_script(js + ".telemetry")
            out["stream_frames_per_s"] = round((f1 - f0) / (t1 - t0), 2)
            out["server_cpu_one_tab_pct"] = round(100 * (c1 - c0) / (t1 - t0), 1)
            out["browser_cpu_pct"] = round(100 * (b1 - b0) / (t1 - t0), 1)  # all of Chromium's processes
            out["recorded_frames"] = tel["recorded_frames"]
            assert tel["recording"], "the page did not start recording"
            ActionChains(browser).key_up(Keys.ARROW_UP).perform()
            browser.execute_script("window.cockpit.latencies_ms.length = 0")
            for i in range(args.presses):
                key = Keys.ARROW_LEFT if i % 2 else Keys.ARROW_RIGHT
                ActionChains(browser).key_down(key).pause(0.12).key_up(key).pause(0.13 + 0.011 * (i % 3)).perform()
            time.sleep(0.5)
            lat = np.array(browser.execute_script(js + ".latencies_ms"))
            out["key_to_frame_ms"] = {
                "median": round(float(np.median(lat)), 1),
                "p90": round(float(np.percentile(lat, 90)), 1),
                "max": round(float(lat.max()), 1),
                "n": int(lat.size),
            }
            per_viewers = {}
            watchers: list[Watcher] = []
            for n in (0, 1, 2, 4):
                while len(watchers) < n:
                    watchers.append(Watcher(port))
                    watchers[-1].start()
                    watchers[-1].connected.wait(10)
                time.sleep(1.0)
                c0, t0 = cpu_s(proc.pid), time.monotonic()
                frames0 = [w.frames for w in watchers]
                time.sleep(args.seconds / 2)
                c1, t1 = cpu_s(proc.pid), time.monotonic()
                got = [(w.frames - f) / (t1 - t0) for w, f in zip(watchers, frames0, strict=True)]
                cpu_pct = round(100 * (c1 - c0) / (t1 - t0), 1)
                per_viewers[n] = {"server_cpu_pct": cpu_pct, "watcher_frames_per_s": [round(g, 1) for g in got]}
            for w in watchers:
                w.stop.set()
                w.join(5)
            slope = np.polyfit(list(per_viewers), [v["server_cpu_pct"] for v in per_viewers.values()], 1)[0]
            out["extra_viewers"] = per_viewers
            out["server_cpu_pct_per_viewer"] = round(float(slope), 2)
            if args.screenshot:
                screenshot(browser, args.screenshot)
        finally:
            browser.quit()
            proc.terminate()
            proc.wait(10)
    print(json.dumps(out, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
