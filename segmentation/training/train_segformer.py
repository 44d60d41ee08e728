"""Train the bundled SegFormer (transformers' SegformerForSemanticSegmentation, a small config) on random
synthetic scenes, to predict the default library's materials.

    python -m segmentation.training.train_segformer --minutes 15 --out /tmp/touchmap_seg/segformer.pt

Frames come from ``scenes.training_frames`` (cached under /tmp, see ``data.py``), labelled with each surface's
apparent material (a camouflaged object is labelled with the material it imitates: the network can only learn
looks). Training uses random crops of randomly rescaled frames, horizontal flips and brightness changes; the
loss is cross-entropy over labelled pixels, classes weighted by inverse square-root frequency.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from transformers import SegformerConfig, SegformerForSemanticSegmentation

from inference.library import default_library
from scenes.synthetic.scene import NO_LABEL
from segmentation.segformer import IMAGENET_MEAN, IMAGENET_STD
from segmentation.training.cli import training_parser
from segmentation.training.budget import Budget
from segmentation.training.data import load_frames


def segformer_config(class_names: list[str]) -> SegformerConfig:
    """A four-stage SegFormer with one block per stage, hidden sizes 16/32/64/128 (about 0.5 M parameters)."""
    return SegformerConfig(hidden_sizes=[16, 32, 64, 128], depths=[1, 1, 1, 1], num_attention_heads=[1, 2, 4, 8],
                           sr_ratios=[8, 4, 2, 1], decoder_hidden_size=128, num_labels=len(class_names),
                           id2label=dict(enumerate(class_names)), label2id={n: i for i, n in enumerate(class_names)},
                           semantic_loss_ignore_index=NO_LABEL)


def batch(color: np.ndarray, labels: np.ndarray, n: int, crop: int, rng: np.random.Generator
          ) -> tuple[torch.Tensor, torch.Tensor]:
    """[n, 3, crop, crop] normalised inputs and [n, crop, crop] long labels from random rescaled crops."""
    xs, ys = [], []
    for i in rng.integers(0, len(color), n):
        s = rng.uniform(0.8, 1.25)
        h, w = labels[i].shape
        size = (max(crop, round(w * s)), max(crop, round(h * s)))
        c = cv2.resize(color[i], size, interpolation=cv2.INTER_LINEAR)
        lab = cv2.resize(labels[i], size, interpolation=cv2.INTER_NEAREST)
        y0, x0 = rng.integers(0, size[1] - crop + 1), rng.integers(0, size[0] - crop + 1)
        c, lab = c[y0:y0 + crop, x0:x0 + crop], lab[y0:y0 + crop, x0:x0 + crop]
        if rng.uniform() < 0.5:
            c, lab = c[:, ::-1], lab[:, ::-1]
        xs.append(np.clip(c.astype(np.float32) / 255.0 * rng.uniform(0.85, 1.15), 0, 1))
        ys.append(lab)
    x = (np.stack(xs) - IMAGENET_MEAN) / IMAGENET_STD
    return torch.from_numpy(x.transpose(0, 3, 1, 2).copy()), torch.from_numpy(np.stack(ys).astype(np.int64))


def class_weights(labels: np.ndarray, k: int) -> torch.Tensor:
    """Inverse square-root frequency of each class among labelled pixels, mean 1 over present classes."""
    counts = np.bincount(labels[labels != NO_LABEL].ravel(), minlength=k)[:k].astype(np.float64)
    w = np.where(counts > 0, 1.0 / np.sqrt(np.maximum(counts, 1)), 0.0)
    return torch.tensor(w / w[counts > 0].mean(), dtype=torch.float32)


def train(color: np.ndarray, labels: np.ndarray, class_names: list[str], steps: int, minutes: float,
          batch_size: int, crop: int, lr: float, seed: int, init: Path | None = None
          ) -> tuple[SegformerForSemanticSegmentation, int]:
    """Train a small SegFormer (fresh, or from the checkpoint ``init``) on frames and their apparent-material
    labels; returns it and the steps taken."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = SegformerForSemanticSegmentation(segformer_config(class_names))
    if init is not None:
        model.load_state_dict(torch.load(init, map_location="cpu")["state_dict"])
    weights = class_weights(labels, len(class_names))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-2)
    budget, log, step = Budget(steps, minutes), [], 0
    model.train()
    while not budget.done(step):
        for group in opt.param_groups:
            group["lr"] = lr * budget.lr_factor(step)
        x, y = batch(color, labels, batch_size, crop, rng)
        logits = F.interpolate(model(pixel_values=x).logits, size=y.shape[1:], mode="bilinear", align_corners=False)
        loss = F.cross_entropy(logits, y, weight=weights, ignore_index=NO_LABEL)
        opt.zero_grad()
        loss.backward()
        opt.step()
        log.append(float(loss.detach()))
        if step % 100 == 0:
            acc = float(((logits.argmax(1) == y) | (y == NO_LABEL)).float().mean())
            print(f"step {step} {budget.elapsed():.0f}s loss {np.mean(log[-100:]):.3f} pixel acc {acc:.3f}",
                  flush=True)
        step += 1
    print(f"stopped after {step} steps, {budget.elapsed():.0f}s", flush=True)
    return model.eval(), step


def main(argv: list[str] | None = None) -> None:
    ap = training_parser(__doc__, "segformer.pt", 4000, 2e-3)
    ap.add_argument("--crop", type=int, default=160)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    frames = load_frames(args.seed, args.frames)
    names = default_library().names
    model, steps = train(frames.color, frames.labels, names, args.steps, args.minutes, args.batch, args.crop,
                         args.lr, args.seed[0], args.init)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict(), "class_names": names, "frames": len(frames.color),
                "seeds": args.seed, "steps": steps}, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
