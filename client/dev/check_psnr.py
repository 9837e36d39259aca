"""Dev tool: the browser viewer's frames against the reference renderer (`nerfhub render`).

Needs a running server (`nerfhub serve --store STORE --port 8765`) and Debian's Chromium.
For each variant id and test view, loads `/?scene=NAME&view=test:I&bench=off&variant=ID`
in headless Chromium (SwiftShader), waits for `window.nerfhub.ready`, calls `capture()`,
renders the same view with `nerfhub render --store ... --variant ID --split test` and prints
the PSNR (RGB, 8-bit, data range 1). Exits 1 when a view is below --min-db.

    .venv/bin/python client/dev/check_psnr.py --store /tmp/viewer-home/store \
        --scene builtin --variant w16-... --variant w64-... --views 0 1 2 3
"""

from __future__ import annotations

import argparse
import base64
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image
from playwright.sync_api import sync_playwright

from nerfhub.offline.evaluate.e2e.config import CHROMIUM, CHROMIUM_ARGS  # docs/facts.md


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) / 255 - b.astype(np.float64) / 255) ** 2))
    return 100.0 if mse < 1e-10 else float(-10 * np.log10(mse))


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--url", default="http://127.0.0.1:8765")
    ap.add_argument("--store", required=True)
    ap.add_argument("--scene", default="builtin")
    ap.add_argument("--variant", action="append", required=True)
    ap.add_argument("--views", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--split", default="test")
    ap.add_argument("--min-db", type=float, default=35.0)
    ap.add_argument("--nerfhub", default=str(Path(sys.executable).with_name("nerfhub")))
    ap.add_argument("--save", help="folder for browser PNGs and diff images")
    args = ap.parse_args()

    cams = json.loads(
        subprocess.run(
            ["curl", "-s", f"{args.url}/scenes/{args.scene}/cameras"],
            check=True,
            capture_output=True,
        ).stdout
    )["cameras"]
    ok = True
    results: dict[str, dict[int, float]] = {}
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=list(CHROMIUM_ARGS))
        for vid in args.variant:
            ref_dir = Path(tmp) / vid
            subprocess.run(
                [
                    args.nerfhub,
                    "render",
                    "--store",
                    args.store,
                    "--name",
                    args.scene,
                    "--variant",
                    vid,
                    "--split",
                    args.split,
                    "--out",
                    str(ref_dir),
                ],
                check=True,
                capture_output=True,
            )
            results[vid] = {}
            for i in args.views:
                rec = next(c for c in cams if c["split"] == args.split and c["index"] == i)
                page = browser.new_page()
                logs: list[str] = []
                page.on("console", lambda m, logs=logs: logs.append(f"{m.type}: {m.text}"))
                page.on("pageerror", lambda e, logs=logs: logs.append(f"pageerror: {e}"))
                page.goto(
                    f"{args.url}/?scene={args.scene}&view={args.split}:{i}&bench=off&variant={vid}"
                )
                try:
                    page.evaluate("window.nerfhub.ready", None)
                except Exception as e:
                    print(f"{vid} view {i}: ready rejected: {e}\n  " + "\n  ".join(logs))
                    ok = False
                    page.close()
                    continue
                cap = page.evaluate("window.nerfhub.capture()")
                got = np.frombuffer(base64.b64decode(cap["rgba"]), np.uint8).reshape(
                    cap["height"], cap["width"], 4
                )[..., :3]
                ref = np.asarray(Image.open(ref_dir / rec["image"]).convert("RGB"))
                if ref.shape != got.shape:
                    print(f"{vid} view {i}: shape {got.shape} vs reference {ref.shape}")
                    ok = False
                    page.close()
                    continue
                db = psnr(got, ref)
                results[vid][i] = db
                diff = np.abs(got.astype(int) - ref.astype(int)).max(axis=-1)
                share = (diff > 0).mean() * 100
                print(
                    f"{vid} view {i}: {db:.2f} dB  (pixels differing: {share:.2f}%, "
                    f">8 levels: {(diff > 8).mean() * 100:.2f}%, max {diff.max()})"
                )
                if args.save:
                    out = Path(args.save)
                    out.mkdir(parents=True, exist_ok=True)
                    Image.fromarray(got).save(out / f"{vid}-{i}-browser.png")
                    Image.fromarray(ref).save(out / f"{vid}-{i}-ref.png")
                    Image.fromarray(np.clip(diff * 8, 0, 255).astype(np.uint8)).save(
                        out / f"{vid}-{i}-diff.png"
                    )
                bad = [m for m in logs if m.startswith(("error", "pageerror", "warning"))]
                if bad:
                    print("  console:\n  " + "\n  ".join(bad))
                if db < args.min_db:
                    ok = False
                page.close()
        browser.close()
    print(json.dumps(results))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
