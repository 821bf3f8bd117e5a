"""Make the README's console screenshots with Debian's headless Chromium.

Run: ``.venv/bin/python scripts/screenshots.py [--out docs/screenshots]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from robot_bridge.network.zenoh_session import free_loopback_port

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "suction_fcn_demo"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/screenshots")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    from console.app import ConsoleApp
    from console.headless import CHROMIUM, FLAGS
    from robot_bridge.cell_config import CellConfig

    shots = [
        ("generated:boxes", "console-bin.png", None),
        (str(REAL), "console-real-scene.png", None),
        ("builtin:sphere", "console-why-no-multi.png", "Why / trace"),
    ]
    with sync_playwright() as p, tempfile.TemporaryDirectory() as tmp:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        for source, name, tab in shots:
            cell = CellConfig.load().with_zenoh(
                router_endpoint=f"tcp/127.0.0.1:{free_loopback_port()}"
            )
            app = ConsoleApp(source, cell, port=free_loopback_port(), audit_path=Path(tmp) / "a.db")
            try:
                while app.view is None:
                    time.sleep(0.05)
                page = browser.new_page(viewport={"width": 1400, "height": 860})
                page.goto(f"http://127.0.0.1:{app.server.get_port()}")
                page.wait_for_selector("canvas", timeout=60000)
                if tab:
                    page.get_by_role("tab", name=tab).click()
                time.sleep(6)
                page.screenshot(path=str(out / name))
                print("wrote", out / name)
                page.close()
            finally:
                app.close()
        browser.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
