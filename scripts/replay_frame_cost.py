#!/usr/bin/env python3
"""Milliseconds per drawn frame of a `resdock replay` page, in a real (headless) Chromium.

Optional measurement tool, not part of the build or the tests (like `mujoco_anchor.py`).
It opens `PAGE?bench=N` in headless Chromium through the DevTools protocol, where the viewer
draws N successive frames synchronously (the arm's and the segment's poses, the synced panels,
the WebGL render, `gl.finish()` included) and writes the mean milliseconds per frame into
`<body data-bench-ms>`; this script reads it back. Real wall time: no virtual time budget.

With SwiftShader (software WebGL on the CPU, the only GL on a machine without a GPU) the figure
is an upper bound on what a laptop's GPU needs; 1000 / ms is the frame rate the page could
sustain while every frame changes (scrubbing, playing at 4x), and the page redraws only when the
frame or the camera changes.

    pip install -r scripts/requirements-replay-frame-cost.txt
    python3 scripts/replay_frame_cost.py episode.html [--frames 100] [--size 1280x800] [--gpu]
"""

import argparse
import json
import os
import socket
import subprocess
import tempfile
import time
import urllib.request

import websocket  # websocket-client


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("page", help="a replay page written by `resdock replay`")
    ap.add_argument("--frames", type=int, default=100, help="frames drawn per measurement")
    ap.add_argument("--size", default="1280x800", help="window size WxH")
    ap.add_argument("--repeat", type=int, default=3, help="page loads measured")
    ap.add_argument("--browser", default="chromium")
    ap.add_argument("--gpu", action="store_true", help="use the machine's GL instead of SwiftShader")
    a = ap.parse_args()
    w, h = a.size.split("x")
    url = "file://" + os.path.abspath(a.page) + f"?bench={a.frames}"
    results = []
    for _ in range(a.repeat):
        port = free_port()
        with tempfile.TemporaryDirectory() as profile:
            args = [
                a.browser,
                "--headless=new",
                "--no-sandbox",
                f"--remote-debugging-port={port}",
                f"--remote-allow-origins=http://127.0.0.1:{port}",
                f"--user-data-dir={profile}",
                f"--window-size={w},{h}",
                "--no-first-run",
            ]
            if not a.gpu:
                args += ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
            proc = subprocess.Popen(args + ["about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                for _ in range(100):
                    try:
                        tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json"))
                        break
                    except OSError:
                        time.sleep(0.1)
                else:
                    raise SystemExit("chromium did not open its DevTools port")
                page = next(t for t in tabs if t.get("type") == "page")
                ws = websocket.create_connection(
                    page["webSocketDebuggerUrl"], timeout=60, origin=f"http://127.0.0.1:{port}"
                )
                n = 0

                def call(method, **params):
                    nonlocal n
                    n += 1
                    ws.send(json.dumps({"id": n, "method": method, "params": params}))
                    while True:
                        m = json.loads(ws.recv())
                        if m.get("id") == n:
                            return m.get("result", {})

                call("Page.enable")
                call("Page.navigate", url=url)
                deadline = time.time() + 120
                ms = None
                while time.time() < deadline:
                    r = call(
                        "Runtime.evaluate",
                        expression="document.body && document.body.dataset.state === 'ready' ? document.body.dataset.benchMs : null",
                        returnByValue=True,
                    )
                    ms = r.get("result", {}).get("value")
                    if ms is not None:
                        break
                    time.sleep(0.2)
                if ms is None:
                    raise SystemExit("the page never reported ready with a bench figure")
                renderer = call(
                    "Runtime.evaluate",
                    expression="(() => { const g = document.createElement('canvas').getContext('webgl2'); const e = g && g.getExtension('WEBGL_debug_renderer_info'); return e ? g.getParameter(e.UNMASKED_RENDERER_WEBGL) : 'unknown'; })()",
                    returnByValue=True,
                )["result"]["value"]
                results.append(float(ms))
                ws.close()
            finally:
                proc.terminate()
                proc.wait(timeout=10)
    best = min(results)
    print(f"{a.page}: {a.frames} frames at {a.size}, {renderer}")
    print("ms per frame: " + ", ".join(f"{r:.2f}" for r in results) + f" (best {best:.2f}: {1000 / best:.0f} fps)")


if __name__ == "__main__":
    main()
