"""Debian's Chromium, headless, as the tests, screenshots and benchmarks drive it.

The flags keep it off the network (this machine has none but the package registries) and on
software WebGL (no GPU)."""

from __future__ import annotations

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--use-gl=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
