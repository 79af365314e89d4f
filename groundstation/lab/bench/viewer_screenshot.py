"""Screenshot of the Rerun web viewer showing a recorded flight, taken with headless Chromium.

    python -m groundstation.lab.bench.viewer_screenshot RUN/flight.rrd docs/rerun_view.png

Serves the recording with ``rerun --web-viewer`` on localhost, opens the page in headless Chromium
(Debian's ``chromium``, software rendering) and drives it over the DevTools protocol: the one-shot
``--screenshot`` flag would capture the loading screen, since the WASM app needs seconds to start.
``make docs-screenshot`` installs what this needs and runs it on a fresh sim flight.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from groundstation.lab.net import free_port


def wait_http(url: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                return r.read().decode()
        except OSError:
            if time.monotonic() > deadline:
                raise SystemExit(f"{url} did not answer within {timeout_s:.0f} s") from None
            time.sleep(0.3)


async def capture(devtools_port: int, page_url: str, png: Path, settle_s: float, size: tuple[int, int]) -> None:
    import websockets

    targets = json.loads(wait_http(f"http://127.0.0.1:{devtools_port}/json/list", 20))
    page = next(t for t in targets if t.get("type") == "page")
    async with websockets.connect(page["webSocketDebuggerUrl"], max_size=64 * 2**20) as ws:
        ids = iter(range(1, 10_000))

        async def call(method: str, **params: object) -> dict:
            n = next(ids)
            await ws.send(json.dumps({"id": n, "method": method, "params": params}))
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("id") == n:
                    if "error" in msg:
                        raise RuntimeError(f"{method}: {msg['error']}")
                    return msg.get("result", {})

        await call(
            "Emulation.setDeviceMetricsOverride", width=size[0], height=size[1], deviceScaleFactor=1, mobile=False
        )
        await call("Page.enable")
        await call("Page.navigate", url=page_url)
        print(f"waiting {settle_s:.0f} s for the viewer to load the recording ...", file=sys.stderr)
        await asyncio.sleep(settle_s)
        shot = await call("Page.captureScreenshot", format="png")
        png.parent.mkdir(parents=True, exist_ok=True)
        png.write_bytes(base64.b64decode(shot["data"]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rrd", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument(
        "--settle", type=float, default=45.0, help="seconds to let the viewer load and play the flight (default 45)"
    )
    ap.add_argument("--size", default="1600x900", help="window size WxH (default 1600x900)")
    args = ap.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("chromium not found: apt-get install chromium (make docs-screenshot does it)")
    rerun = Path(sys.executable).parent / "rerun"
    web_port, grpc_port, devtools_port = free_port(), free_port(), free_port()
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    serve = ["--web-viewer", "--web-viewer-port", str(web_port), "--port", str(grpc_port), "--bind", "127.0.0.1"]
    server = subprocess.Popen(
        [str(rerun), *serve, str(args.rrd)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # rerun serves from child processes: stop the whole group afterwards
    )
    width, height = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory(prefix="tombo-chromium-") as profile:
        flags = ["--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
        browser = subprocess.Popen(
            [
                chromium,
                *flags,
                f"--remote-debugging-port={devtools_port}",
                f"--user-data-dir={profile}",
                f"--window-size={width},{height}",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            wait_http(f"http://127.0.0.1:{web_port}/", 30)
            proxy = f"rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
            url = f"http://127.0.0.1:{web_port}/?url={proxy}"
            asyncio.run(capture(devtools_port, url, args.png, args.settle, (width, height)))
        finally:
            browser.terminate()
            browser.wait(10)
            os.killpg(server.pid, signal.SIGTERM)
            try:
                server.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)
                server.wait(10)
    print(f"screenshot: {args.png} ({args.png.stat().st_size} bytes) of {args.rrd}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
