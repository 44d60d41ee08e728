"""A point query as a picture (``app.py query MAP --point X Y Z --plot PNG``): the point's class probabilities
as bars and its friction density (eq. 6, ``fusion.query.friction_density``) as a curve, drawn with Pillow
(the same two plots the web viewer's click shows)."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from inference.errors import InputError

if TYPE_CHECKING:
    from fusion.grid import SemanticMap

WIDTH, HEIGHT = 900, 420
TOP_CLASSES = 8


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size)
    except TypeError:  # Pillow without FreeType sizes
        return ImageFont.load_default()


def write_query_plot(smap: "SemanticMap", point: Any, path: str | Path) -> Path:
    """Draw the query at ``point`` (3,) into the PNG ``path``; returns the path. Raises ``InputError`` if the
    point is not 3 finite numbers or the file cannot be written."""
    from PIL import Image, ImageDraw

    from fusion.query import friction_density
    from fusion.web import density_grid

    p = np.asarray(point, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise InputError(f"the point must be 3 finite numbers, got {point!r}")
    q = smap.query(p[None])
    x = density_grid()
    f = friction_density(smap, p[None], x)[0]
    names, colors = smap.library.names, smap.library.colors()
    img = Image.new("RGB", (WIDTH, HEIGHT), (255, 255, 255))
    d = ImageDraw.Draw(img)
    small, big = _font(13), _font(16)
    observed = bool(q.observed[0])
    label = names[int(q.label[0])] if observed else "no class evidence (prior)"
    d.text((16, 10), f"point ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}): {label}, friction "
                     f"{float(q.friction_mean[0]):.4f} ± {float(q.friction_std[0]):.4f}, entropy "
                     f"{float(q.entropy[0]):.4f} nats", fill=(0, 0, 0), font=big)
    # bars: the most likely classes
    probs = q.probs[0].astype(np.float64)
    order = np.argsort(-probs)[:TOP_CLASSES]
    x0, y0, bw, rh = 110, 60, 250, 38
    d.text((16, 40), "class probabilities", fill=(0, 0, 0), font=small)
    for r, c in enumerate(order):
        y = y0 + r * rh
        d.text((16, y + 8), names[c], fill=(0, 0, 0), font=small)
        d.rectangle([x0, y + 4, x0 + max(1, int(round(probs[c] * bw))), y + rh - 8],
                    fill=tuple(int(v) for v in colors[c]), outline=(60, 60, 60))
        d.text((x0 + probs[c] * bw + 6, y + 8), f"{probs[c]:.4f}", fill=(0, 0, 0), font=small)
    # curve: the density over the grid
    left, right, top, bottom = 480, WIDTH - 20, 60, HEIGHT - 50
    d.text((left, 40), "friction density (eq. 6)", fill=(0, 0, 0), font=small)
    d.line([left, bottom, right, bottom], fill=(0, 0, 0))
    d.line([left, top, left, bottom], fill=(0, 0, 0))
    peak = float(f.max()) if np.isfinite(f).all() and f.max() > 0 else 1.0
    sx = (right - left) / (x[-1] - x[0])
    sy = (bottom - top) / peak
    for t in np.arange(0.0, 3.01, 0.5):
        px = left + (t - x[0]) * sx
        d.line([px, bottom, px, bottom + 4], fill=(0, 0, 0))
        d.text((px - 8, bottom + 8), f"{t:.1f}", fill=(0, 0, 0), font=small)
    d.text((right - 90, 40), f"peak {peak:.3g}", fill=(0, 0, 0), font=small)
    d.text(((left + right) / 2 - 50, bottom + 26), "friction coefficient", fill=(0, 0, 0), font=small)
    mean = float(q.friction_mean[0])
    if np.isfinite(mean) and x[0] <= mean <= x[-1]:
        mx = left + (mean - x[0]) * sx
        d.line([mx, top, mx, bottom], fill=(0, 150, 200), width=1)
    pts = [(left + (xi - x[0]) * sx, bottom - fi * sy) for xi, fi in zip(x, np.nan_to_num(f))]
    d.line(pts, fill=(200, 60, 0), width=2)
    out = Path(path)
    try:
        img.save(out, format="PNG")
    except (OSError, ValueError) as e:
        raise InputError(f"{out}: cannot write the plot ({e})") from None
    return out
