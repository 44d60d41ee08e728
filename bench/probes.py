"""Probe efficacy: does touch correct vision? (for the shipped presets; the README's table)

For each case (true material seen as a look-alike) a voxel's vision state is built the way the fusion builds
it (``add_vision_evidence`` once per frame, from the preset's fresh prior) with class probabilities 75% on the
look-alike, 20% on the truth and 5% spread over the rest; then contiguous runs of held-out measurements of the
truth are applied one sample at a time with ``bmm_update``. Reported: the share of runs in which the truth
becomes the top class within 20 samples, the median number of samples it took, and the false-flip rate when
vision was right (probes from the look-alike itself, vision 75% on it and 20% on the other): the share of runs
whose top class after 20 samples is not the probed material. A calibration sweep varies the preset's cap and
kappa_max, and how many of the 20 drag samples are applied (drags are strongly autocorrelated).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from inference.bmm import bmm_update
from inference.dirichlet import add_vision_evidence
from inference.library import MaterialLibrary, default_library, heldout_samples
from inference.presets import Preset, get_preset

CASES = [("ice", "flooring"), ("wood", "rocks"), ("hard_rubber", "concrete")]
MAX_SAMPLES = 20
RUN_STEP = 4


def measured_library() -> MaterialLibrary:
    lib = default_library()
    return lib.subset([m.name for m in lib.materials if m.measured])


def probe_runs(name: str, length: int = MAX_SAMPLES, step: int = RUN_STEP) -> np.ndarray:
    """Contiguous runs of ``length`` held-out samples, one starting every ``step`` samples of each block."""
    runs = [blk[s:s + length] for blk in heldout_samples(name) for s in range(0, len(blk) - length + 1, step)]
    return np.array(runs)


def vision_state(preset: Preset, lib: MaterialLibrary, top: str, second: str, frames: int) -> np.ndarray:
    """beta after ``frames`` frames that each say 75% ``top``, 20% ``second``, 5% spread over the rest."""
    k = lib.k
    p = np.full(k, 0.05 / (k - 2))
    p[lib.index(top)], p[lib.index(second)] = 0.75, 0.20
    beta = preset.initial_beta(k)
    for _ in range(frames):
        beta = add_vision_evidence(beta, p, preset.frame_weight, preset.concentration_cap)
    return beta


def run_case(preset: Preset, lib: MaterialLibrary, top: str, second: str, probed: str,
             frames: int, every: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(first sample index at which ``probed`` is the top class or -1, final top class) for every run,
    applying every ``every``-th sample of each run."""
    runs = probe_runs(probed)[:, ::every]
    n = len(runs)
    a, kappa, b, gamma = (np.tile(x, (n, 1)) for x in preset.normal_gamma_prior(lib))
    beta = np.tile(vision_state(preset, lib, top, second, frames), (n, 1))
    target = lib.index(probed)
    first = np.full(n, -1)
    for t in range(runs.shape[1]):
        beta, a, kappa, b, gamma = bmm_update(beta, a, kappa, b, gamma, runs[:, t])
        first[(first < 0) & (beta.argmax(axis=-1) == target)] = t + 1
    return first, beta.argmax(axis=-1)


def efficacy(preset: Preset, frames: int, lib: MaterialLibrary | None = None, every: int = 1) -> list[dict]:
    lib = lib or measured_library()
    out = []
    for truth, look in CASES:
        first, _ = run_case(preset, lib, look, truth, truth, frames, every)
        _, final_right = run_case(preset, lib, look, truth, look, frames, every)
        flipped_to = np.bincount(final_right[final_right != lib.index(look)], minlength=lib.k)
        out.append({"truth": truth, "look": look, "runs": len(first),
                    "corrected": float((first > 0).mean()),
                    "median_samples": float(np.median(first[first > 0])) if (first > 0).any() else None,
                    "false_flip": float((final_right != lib.index(look)).mean()),
                    "false_flip_to": lib.names[int(flipped_to.argmax())] if flipped_to.any() else None,
                    "concentration": float(vision_state(preset, lib, look, truth, frames).sum())})
    return out


def separability(truth: str, look: str) -> float:
    """Share of held-out 20-sample runs of ``truth`` whose mean is nearer its prior mean than ``look``'s."""
    lib = measured_library()
    m = probe_runs(truth).mean(axis=1)
    mt, ml = lib.prior_means()[lib.index(truth)], lib.prior_means()[lib.index(look)]
    return float((np.abs(m - mt) < np.abs(m - ml)).mean())


def run() -> list[dict]:
    rows = []
    for name in ("paper", "default"):
        preset = get_preset(name)
        for frames in (10, 100):
            for r in efficacy(preset, frames):
                label = f"{name:7s} {frames:3d} frames (sum beta {r['concentration']:.0f}) {r['truth']} seen as {r['look']}"
                rows.append({"name": label + ": corrected within 20", "value": r["corrected"] * 100, "unit": "%",
                             "target": ">= 95" if name == "default" else None,
                             "ok": r["corrected"] >= 0.95 if name == "default" else None,
                             "note": f"median {r['median_samples']} samples, {r['runs']} runs"})
                rows.append({"name": label + ": false flips", "value": r["false_flip"] * 100, "unit": "%",
                             "target": "<= 1" if name == "default" else None,
                             "ok": r["false_flip"] <= 0.01 if name == "default" else None,
                             "note": f"mostly to {r['false_flip_to']}" if r["false_flip_to"] else ""})
    pairs = CASES + [("rocks", "hard_rubber"), ("concrete", "hard_rubber")]
    for truth, look in pairs:
        rows.append({"name": f"separability {truth} vs {look}: runs nearer the truth's mean", "value":
                     separability(truth, look) * 100, "unit": "%",
                     "note": "friction alone tells them apart only this often"})
    base = get_preset("default")
    sweep = [(f"cap {cap:g}, kappa_max {kmax:g}", replace(base, concentration_cap=cap, kappa_max=kmax), 1)
             for cap, kmax in ((3.0, 1000.0), (5.0, 1000.0), (10.0, 1000.0), (20.0, 1000.0), (5.0, 20.0), (5.0, 1.0))]
    # Drags are strongly autocorrelated (lag-1 0.85-0.91 in the held-out runs): fewer, spaced samples of
    # the same 20 carry nearly the same information and less false certainty.
    sweep += [(f"default, 1 in {n} of the 20 drag samples", base, n) for n in (2, 4)]
    for label, preset, every in sweep:
        res = efficacy(preset, 100, every=every)
        rows.append({"name": f"calibration sweep: {label}", "value": min(r["corrected"] for r in res) * 100,
                     "unit": "% worst", "note": "corrected " + ", ".join(f"{r['truth']} {r['corrected']:.0%}" for r in res)
                     + "; false flips " + ", ".join(f"{r['look']} {r['false_flip']:.0%}" for r in res)})
    return rows
