"""Run every benchmark section, print one table and write ``bench/results.json``.

Each section module has ``run() -> list[dict]``; a row has ``name``, ``value``, ``unit`` and optionally
``target`` (text), ``ok`` (bool, whether the target is met) and ``note``. Timings are ratios against a peer
measured in the same run wherever one exists.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path

SECTIONS = ["bench.inference", "bench.probes", "bench.scenes", "bench.fusion", "bench.segmentation",
            "bench.process", "bench.tracking", "bench.robot"]


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    ap.add_argument("--only", nargs="*", help="section names to run (e.g. probes fusion)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results.json")))
    args = ap.parse_args(argv)
    results = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                           "platform": platform.platform()},
               "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "sections": {}}
    for mod_name in SECTIONS:
        short = mod_name.split(".")[-1]
        if args.only and short not in args.only:
            continue
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as e:
            if e.name == mod_name:
                continue
            raise
        print(f"\n== {short} ==", flush=True)
        t0 = time.perf_counter()
        rows = mod.run()
        results["sections"][short] = {"rows": rows, "seconds": time.perf_counter() - t0}
        w = max((len(r["name"]) for r in rows), default=10)
        for r in rows:
            ok = {True: "ok", False: "MISS", None: ""}[r.get("ok")]
            tgt = f"target {r['target']}" if r.get("target") else ""
            print(f"  {r['name']:<{w}}  {_fmt(r['value']):>10} {r.get('unit', ''):<10} {tgt:<18} {ok:<4} "
                  f"{r.get('note', '')}", flush=True)
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
