#!/usr/bin/env python3
"""Screenshots of the web HMI for docs/images, from a finished run's folder.

    .venv/bin/python launch_scripts/hmi_screenshots.py RUN_DIR OUT_DIR [--at S] [--search BUS]

Replays RUN_DIR with ``pvq hmi --bag RUN_DIR --speed 0 --until S`` (default 1.2 s: the thesis' Bus5 link cut,
after both breaker events), opens the page in Debian's headless Chromium (Selenium, a test dependency:
``launch_scripts/setup.sh --test``), searches for BUS (default 6) and writes OUT_DIR/hmi_thesis.png.
"""

from __future__ import annotations

import argparse
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--at", type=float, default=1.2, help="sim time shown (default 1.2 s)")
    parser.add_argument("--search", default="6", help="the bus searched for (default 6)")
    parser.add_argument("--name", default="hmi_thesis.png", help="the file written in OUT_DIR")
    args = parser.parse_args()
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        sys.exit("hmi_screenshots.py: needs selenium (launch_scripts/setup.sh --test)")
    browser, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if browser is None or driver is None:
        sys.exit("hmi_screenshots.py: needs chromium and chromium-driver (apt-get install chromium chromium-driver)")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    replay = subprocess.Popen([sys.executable, "-m", "pvq_nodes", "hmi", "--bag", str(args.run_dir), "--speed", "0",
                               "--until", str(args.at), "--listen", f"127.0.0.1:{port}", "--timeout", "120"],
                              cwd=ROOT / "pvq_nodes", stderr=subprocess.PIPE, text=True)
    try:
        for line in replay.stderr:
            sys.stderr.write(line)
            if "replayed" in line or "error" in line:
                break
        options = webdriver.ChromeOptions()
        options.binary_location = browser
        for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1600,1300"):
            options.add_argument(argument)
        page = webdriver.Chrome(service=Service(driver), options=options)
        try:
            page.get(f"http://127.0.0.1:{port}/")
            time.sleep(2.0)
            page.find_element("id", "bus-search").send_keys(f"{args.search}\n")
            time.sleep(1.0)
            args.out_dir.mkdir(parents=True, exist_ok=True)
            page.save_screenshot(str(args.out_dir / args.name))
        finally:
            page.quit()
    finally:
        replay.terminate()
        replay.wait(timeout=10)
    print(args.out_dir / args.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
