"""The command-line options both training scripts share."""
from __future__ import annotations

import argparse
from pathlib import Path


def training_parser(doc: str, out_name: str, steps: int, lr: float) -> argparse.ArgumentParser:
    """A parser with --out, --seed, --frames, --steps, --minutes, --batch, --lr, --threads and --init."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("/tmp/touchmap_seg") / out_name)
    ap.add_argument("--seed", type=int, nargs="+", default=[1000],
                    help="scene seeds of the training frames (each gives --frames frames; the first seeds the run)")
    ap.add_argument("--frames", type=int, default=1200, help="frames per seed")
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--minutes", type=float, default=18.0)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=lr)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--init", type=Path, help="start from this checkpoint's weights (a fresh schedule)")
    return ap
