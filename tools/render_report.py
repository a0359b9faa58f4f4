"""Render an HTML report to a PNG screenshot with headless chromium (to look at what a reader sees).

Usage: ``python tools/render_report.py out/report.html [-o report.png] [--width 1400] [--height 4000]``

Needs Debian's chromium (``apt-get install -y chromium``); the browser runs without network, sync, GPU or a
persistent profile, and the page itself loads nothing from outside.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "chrome")


def find_chromium() -> str | None:
    """Path of a chromium executable on PATH (or /usr/bin/chromium), None when absent."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None


def render(html_path: str | Path, png_path: str | Path, width: int = 1400, height: int = 4000,
           timeout_s: float = 90.0) -> Path:
    """Screenshot ``html_path`` into ``png_path`` (width x height pixels); returns the PNG path."""
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("chromium not found (apt-get install -y chromium)")
    html_path = Path(html_path).resolve()
    png_path = Path(png_path).resolve()
    with tempfile.TemporaryDirectory(prefix="fgnav-chromium-") as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars",
               f"--user-data-dir={profile}", f"--screenshot={png_path}", f"--window-size={width},{height}",
               html_path.as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    if proc.returncode != 0 or not png_path.exists():
        raise RuntimeError(f"chromium failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return png_path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("html")
    p.add_argument("-o", "--output", default=None, help="PNG path (default: beside the HTML)")
    p.add_argument("--width", type=int, default=1400)
    p.add_argument("--height", type=int, default=4000)
    args = p.parse_args(argv)
    out = args.output or str(Path(args.html).with_suffix(".png"))
    print(render(args.html, out, args.width, args.height))
    return 0


if __name__ == "__main__":
    sys.exit(main())
