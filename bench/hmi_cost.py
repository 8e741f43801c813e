"""What the web HMI costs the realtime loops: one supervised realtime experiment
with no browser on the page, then the same with headless Chromium on it
(streaming the trends, 20 samples/s), one after the other, same length.

Reported per run: the controller's tick lateness and round trip (its
metrics.json), the supervisor's scan lateness over its last 2000 scans, its
missed scans and its longest GC pause (metrics.json's ``supervisor``), and the ratio
with/without of the controller's p99 lateness.

    python -m bench.hmi_cost [--seconds 30] [--out DIR] [--browser-first]

Run under ``flock /tmp/twinrig-rt.lock`` next to other realtime work.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from paper.arx import TABLE1_G1, TABLE1_G2


def _browser(url: str, profile: str) -> Any:
    # selenium (the dev extra) is needed by this bench only
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
                "--window-size=1500,1250"):
        opts.add_argument(arg)
    d = webdriver.Chrome(service=Service(shutil.which("chromedriver") or "chromedriver"),
                         options=opts)
    d.get(url)
    return d


def one(out: Path, seconds: float, with_browser: bool, ident: Path) -> dict[str, Any]:
    p = subprocess.Popen([sys.executable, "-m", "twinrig.cli", "experiment", "sine",
                          "--clock", "realtime", "--supervisor", "--duration", f"{seconds:g}",
                          "--ident", str(ident), "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    driver = None
    assert p.stderr is not None
    try:
        for line in p.stderr:
            if "operator station:" in line:
                if with_browser:
                    driver = _browser(line.split("operator station:")[1].strip(),
                                      tempfile.mkdtemp(prefix="hmi-bench-"))
                break
        p.communicate(timeout=seconds + 120)
    finally:
        if driver is not None:
            driver.quit()
        if p.poll() is None:
            p.kill()
    m = json.loads((out / "metrics.json").read_text())
    sup = m["supervisor"]
    t = m["timing"]
    return {"browser": with_browser, "ticks": t["ticks"], "missed_periods": t["missed_periods"],
            "lateness_ms": {k: round(v * 1e3, 3) for k, v in t["lateness_s"].items()},
            "round_trip_ms": {k: round(v * 1e3, 3) for k, v in t["round_trip_s"].items()},
            "controller_gc_max_ms": round(t.get("gc", {}).get("max_pause_s", 0.0) * 1e3, 3),
            "supervisor_scan_lateness_ms": {k: sup.get(f"scan_{k}_us", -1) / 1e3
                                            for k in ("p50", "p99", "max")},
            "supervisor_missed_scans": sup.get("missed_scans"),
            "supervisor_gc_max_ms": sup.get("gc_max_pause_us", -1) / 1e3}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--browser-first", action="store_true",
                    help="the run with the browser first (to see the order's effect)")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="hmi-cost-"))
    out.mkdir(parents=True, exist_ok=True)
    ident = out / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    order = [("without", False), ("with", True)]
    runs = [one(out / name, args.seconds, browser, ident)
            for name, browser in (order[::-1] if args.browser_first else order)]
    runs.sort(key=lambda r: bool(r["browser"]))  # without, with
    res = {"seconds": args.seconds, "browser_first": args.browser_first, "runs": runs,
           "lateness_p99_ratio": round(runs[1]["lateness_ms"]["p99"]
                                       / runs[0]["lateness_ms"]["p99"], 2),
           "when": time.strftime("%Y-%m-%d %H:%M:%S")}
    (out / "hmi_cost.json").write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
