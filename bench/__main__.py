"""Run every benchmark section, print one table and write ``bench/results.json``.

With ``--only``, the sections run replace theirs in the existing file and the others (and its notes) are kept.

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


def _existing(path: Path) -> dict:
    """The results file at ``path`` to update, or an empty one where there is none (or it does not parse)."""
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return {"sections": {}}
    return old if isinstance(old, dict) and isinstance(old.get("sections"), dict) else {"sections": {}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    ap.add_argument("--only", nargs="*", help="section names to run (e.g. probes fusion)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results.json")))
    args = ap.parse_args(argv)
    out = Path(args.out)
    results = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                           "platform": platform.platform()},
               "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "sections": {}}
    if args.only:
        results = dict(_existing(out), machine=results["machine"], started=results["started"])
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
        started, t0 = time.strftime("%Y-%m-%dT%H:%M:%S"), time.perf_counter()
        rows = mod.run()
        results["sections"][short] = {"rows": rows, "seconds": time.perf_counter() - t0, "started": started}
        w = max((len(r["name"]) for r in rows), default=10)
        for r in rows:
            ok = {True: "ok", False: "MISS", None: ""}[r.get("ok")]
            tgt = f"target {r['target']}" if r.get("target") else ""
            print(f"  {r['name']:<{w}}  {_fmt(r['value']):>10} {r.get('unit', ''):<10} {tgt:<18} {ok:<4} "
                  f"{r.get('note', '')}", flush=True)
    out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
