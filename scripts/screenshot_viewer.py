"""Screenshot of the served web viewer with its default blueprint, in headless Chromium.

Runs a scenario with ``--serve``, opens the printed URL in Debian's Chromium
(driven by Playwright, no browser download), waits for the viewer to load the
data and saves a PNG.  Needs ``pip install .[browser]`` and
``apt-get install chromium``.

    python scripts/screenshot_viewer.py [--scenario ideal] [--set sim.gravity=0] \
        [--out docs/viewer.png]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="ideal")
    ap.add_argument("--set", dest="overrides", action="append", default=["sim.gravity=0"])
    ap.add_argument("--out", default="docs/viewer.png")
    ap.add_argument("--wait", type=float, default=240.0,
                    help="seconds to let the viewer load the whole run: the legends and time axes"
                    " move when the run has ended (200 s were needed here, software-rendered)")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    cmd = [sys.executable, "-m", "telerecon", "run", args.scenario, "--serve"]
    for o in args.overrides:
        cmd += ["--set", o]
    server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        url = None
        for line in server.stderr:
            if m := re.search(r"(http://(?:localhost|127\.0\.0\.1|\[::1\]):\d+/\S*)", line):
                url = m.group(1)
                break
        if url is None:
            print("the scenario did not print a viewer URL", file=sys.stderr)
            return 1
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=args.chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1920, "height": 1080})
            page.goto(url)
            time.sleep(args.wait)
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=args.out)
            browser.close()
        print(f"saved {args.out} ({url})")
        return 0
    finally:
        server.terminate()
        server.wait(timeout=10)


if __name__ == "__main__":
    sys.exit(main())
