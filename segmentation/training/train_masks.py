"""Train the bundled class-agnostic mask model (MaskNet, YOLOv8-seg layout) on random synthetic scenes.

    python -m segmentation.training.train_masks --minutes 15 --out /tmp/touchmap_seg/masks.pt

Frames come from ``scenes.training_frames`` (cached under /tmp, see ``data.py``), are letterboxed exactly as at
inference (``segmentation.fastsam.letterbox``) and augmented with horizontal flips and brightness changes.
Every object surface (floor, walls, objects) is an instance. The run stops after ``--steps`` steps or
``--minutes`` minutes, whichever comes first (``budget.Budget``: warm-up, then a cosine learning rate).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from segmentation.fastsam import letterbox
from segmentation.training.cli import training_parser
from segmentation.training.budget import Budget
from segmentation.training.data import load_frames
from segmentation.training.mask_loss import losses
from segmentation.training.mask_model import STRIDES, MaskNet, anchor_centres

SIZE = 320
MIN_AREA = 16
"""Instances smaller than this (input pixels) count as background."""


def prepare(color: np.ndarray, instances: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Letterboxed images [N, S, S, 3] uint8 and compact instance maps [N, S, S] uint8 (0 = none, ids by
    decreasing area)."""
    imgs = np.empty((len(color), size, size, 3), np.uint8)
    inst = np.zeros((len(color), size, size), np.uint8)
    for i, (c, m) in enumerate(zip(color, instances)):
        imgs[i], lb = letterbox(c, size)
        h, w = round(m.shape[0] * lb.sy), round(m.shape[1] * lb.sx)
        small = cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST)
        ids, inv, counts = np.unique(small, return_inverse=True, return_counts=True)
        keep = (ids > 0) & (counts >= MIN_AREA)
        rank = np.zeros(len(ids), np.int64)
        rank[np.flatnonzero(keep)[np.argsort(-counts[keep], kind="stable")]] = np.arange(1, keep.sum() + 1)
        inst[i, lb.top:lb.top + h, lb.left:lb.left + w] = np.minimum(rank[inv.reshape(h, w)], 255)
    return imgs, inst


def batch(imgs: np.ndarray, inst: np.ndarray, idx: np.ndarray, rng: np.random.Generator
          ) -> tuple[torch.Tensor, torch.Tensor]:
    """One augmented batch: [B, 3, S, S] float input in 0..1 and [B, S, S] long id maps."""
    x = imgs[idx].astype(np.float32) / 255.0
    m = inst[idx].astype(np.int64)
    flip = rng.uniform(size=len(idx)) < 0.5
    x[flip], m[flip] = x[flip, :, ::-1], m[flip, :, ::-1]
    x *= rng.uniform(0.8, 1.2, size=(len(idx), 1, 1, 1)).astype(np.float32)
    return torch.from_numpy(np.clip(x, 0, 1).transpose(0, 3, 1, 2).copy()), torch.from_numpy(m.copy())


def train(imgs: np.ndarray, inst: np.ndarray, steps: int, minutes: float, batch_size: int, lr: float,
          seed: int, init: Path | None = None) -> tuple[MaskNet, int]:
    """Train a MaskNet (fresh, or from the checkpoint ``init``) on letterboxed images and id maps; returns it
    and the steps taken."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = MaskNet()
    if init is not None:
        model.load_state_dict(torch.load(init, map_location="cpu")["state_dict"])
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    size = imgs.shape[1]
    centres = torch.cat([anchor_centres(size // s, size // s, s, torch.device("cpu")) for s in STRIDES])
    budget, log, step = Budget(steps, minutes), [], 0
    while not budget.done(step):
        for group in opt.param_groups:
            group["lr"] = lr * budget.lr_factor(step)
        x, m = batch(imgs, inst, rng.integers(0, len(imgs), batch_size), rng)
        parts = losses(model.raw(x), m, centres)
        opt.zero_grad()
        parts["total"].backward()
        opt.step()
        log.append([float(parts[k].detach()) for k in ("total", "box", "score", "mask")])
        if step % 50 == 0:
            mean = np.mean(log[-50:], axis=0)
            print(f"step {step} {budget.elapsed():.0f}s loss {mean[0]:.3f} box {mean[1]:.3f} "
                  f"score {mean[2]:.3f} mask {mean[3]:.3f}", flush=True)
        step += 1
    print(f"stopped after {step} steps, {budget.elapsed():.0f}s", flush=True)
    return model.eval(), step


def main(argv: list[str] | None = None) -> None:
    ap = training_parser(__doc__, "masks.pt", 1500, 3e-3)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    frames = load_frames(args.seed, args.frames)
    imgs, inst = prepare(frames.color, frames.instances, SIZE)
    print(f"{len(imgs)} frames, up to {inst.max()} instances a frame", flush=True)
    model, steps_done = train(imgs, inst, args.steps, args.minutes, args.batch, args.lr, args.seed[0], args.init)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict(), "size": SIZE, "frames": len(imgs), "seeds": args.seed,
                "steps": steps_done}, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
